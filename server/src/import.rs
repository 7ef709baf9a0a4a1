//! `ImportMap`: a new map holding the tiles a client streams (an `hrmap map export` file, or a
//! map converted from the official HRMapNet code), checked whole before anything is written,
//! then stored in one transaction ([`crate::store::Store::import_map`]).
//!
//! Refused with `INVALID_ARGUMENT` and nothing written: an empty stream, a first message
//! without the map, a later message with one, a bad name or policy, a tile key twice, a tile
//! whose planes do not decode to exactly 3 x 256 x 256 bytes, a value outside the policy's
//! `[v_min, v_max]`, more than [`MAX_IMPORT_TILES`] tiles. An existing name is
//! `ALREADY_EXISTS`, a full server `RESOURCE_EXHAUSTED`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use hrmap_core::{Policy, Tile, TileKey};
use hrmap_proto::{v1, Bytes, CreateMap, ImportChunk};
use tonic::Streaming;

use crate::error::{Result, ServerError};
use crate::state::{MapState, Registry};
use crate::store::Store;

/// Most tiles one import may hold (512 x 512 tiles: a square of 39 km).
pub const MAX_IMPORT_TILES: usize = 512 * 512;

/// Where an import goes.
pub struct ImportTarget<'a> {
    /// Database.
    pub store: &'a Store,
    /// Maps.
    pub registry: &'a Registry,
    /// A cluster node (maps also come from the database).
    pub cluster: bool,
    /// Serializes map creation.
    pub create_lock: &'a tokio::sync::Mutex<()>,
    /// `--max-maps`.
    pub max_maps: usize,
}

/// Reads the whole stream, checks it, and creates the map; returns it.
pub async fn import(
    target: ImportTarget<'_>,
    mut stream: Streaming<v1::ImportMapChunk>,
) -> Result<Arc<MapState>> {
    let stream_error =
        |e: tonic::Status| ServerError::InvalidArgument(format!("the import stream failed: {e}"));
    let first = stream
        .message()
        .await
        .map_err(stream_error)?
        .ok_or_else(|| {
            ServerError::InvalidArgument(
                "the import stream is empty: its first message names the map".into(),
            )
        })?;
    let first = ImportChunk::try_from(first)?;
    let CreateMap { name, policy } = first.map.ok_or_else(|| {
        ServerError::InvalidArgument(
            "the first message of an import must carry map (its name and policy)".into(),
        )
    })?;
    crate::grpc::validate_map_name(&name)?;
    policy.validate_for_new_map()?;
    if crate::catalog::find(target.store, target.registry, target.cluster, &name)
        .await
        .is_ok()
    {
        return Err(ServerError::MapExists(name));
    }
    let mut tiles = BTreeMap::new();
    add_checked(&mut tiles, first.tiles, policy).await?;
    while let Some(message) = stream.message().await.map_err(stream_error)? {
        let chunk = ImportChunk::try_from(message)?;
        if chunk.map.is_some() {
            return Err(ServerError::InvalidArgument(
                "only the first message of an import may carry map".into(),
            ));
        }
        add_checked(&mut tiles, chunk.tiles, policy).await?;
    }
    let _creating = target.create_lock.lock().await;
    if target.cluster {
        crate::cluster::maps::refresh(target.store, target.registry).await?;
    }
    if target.registry.contains(&name) {
        return Err(ServerError::MapExists(name));
    }
    if target.registry.count() >= target.max_maps {
        return Err(ServerError::TooManyMaps {
            limit: target.max_maps,
        });
    }
    let tiles: Vec<(TileKey, Bytes)> = tiles.into_iter().collect();
    let row = target.store.import_map(&name, &policy, &tiles).await?;
    // One upload (the import's log row), the tiles in the store, loaded when used.
    let map = Arc::new(MapState::new(
        row.id,
        row.name,
        policy,
        HashMap::new(),
        1,
        row.checkpoint_seq,
    ));
    map.set_checkpoint_seq(row.checkpoint_seq);
    map.set_compacted_seq(row.compacted_seq);
    map.set_cold(tiles.iter().map(|(k, _)| *k));
    target.registry.insert(map.clone());
    tracing::info!(
        map = %map.name,
        policy = policy.kind.as_str(),
        tiles = tiles.len(),
        seq = row.checkpoint_seq,
        "map imported"
    );
    Ok(map)
}

/// Checks `new` (decoding each tile, off the async threads) and adds it to `tiles`.
async fn add_checked(
    tiles: &mut BTreeMap<TileKey, Bytes>,
    new: Vec<(TileKey, u64, Bytes)>,
    policy: Policy,
) -> Result<()> {
    if tiles.len() + new.len() > MAX_IMPORT_TILES {
        return Err(ServerError::InvalidArgument(format!(
            "an import holds at most {MAX_IMPORT_TILES} tiles"
        )));
    }
    // Against the earlier messages and within this one.
    let mut seen = std::collections::HashSet::new();
    for (key, _, _) in &new {
        if tiles.contains_key(key) || !seen.insert(*key) {
            return Err(ServerError::InvalidArgument(format!(
                "tile {key} appears twice in the import"
            )));
        }
    }
    let new = tokio::task::spawn_blocking(move || {
        for (key, _, data) in &new {
            check_tile(*key, data, &policy)?;
        }
        Ok::<_, ServerError>(new)
    })
    .await
    .map_err(|e| ServerError::Serve(format!("an import check failed: {e}")))??;
    tiles.extend(new.into_iter().map(|(k, _, d)| (k, d)));
    Ok(())
}

/// A tile's planes decode to exactly one tile, every value within the policy's range.
pub fn check_tile(key: TileKey, data: &[u8], policy: &Policy) -> Result<()> {
    let tile = Tile::decode_zstd(data)
        .map_err(|e| ServerError::InvalidArgument(format!("tile {key}: {e}")))?;
    let (lo, hi) = (policy.params.v_min, policy.params.v_max);
    if let Some(v) = tile.as_bytes().iter().find(|&&v| v < lo || v > hi) {
        return Err(ServerError::InvalidArgument(format!(
            "tile {key} holds the value {v}, outside the policy's [{lo}, {hi}]"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_are_checked_for_size_and_range() {
        let key = TileKey::new(1, -2);
        let policy = Policy::hrmapnet();
        let ok = Tile::filled(100).encode_zstd(1);
        check_tile(key, &ok, &policy).unwrap();
        let low = Tile::filled(1).encode_zstd(1);
        let e = check_tile(key, &low, &policy).unwrap_err().to_string();
        assert!(e.contains("value 1, outside the policy's [2, 240]"), "{e}");
        let short = hrmap_core::compress(&[100u8; 1000], 1);
        assert!(check_tile(key, &short, &policy).is_err());
        assert!(check_tile(key, b"not zstd", &policy).is_err());
    }
}
