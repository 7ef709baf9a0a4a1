//! Reads on any cluster node, as of the log's head: the stored tiles, plus the uploads of the
//! log after each tile's stored version (from its bucket's checkpoint on) that touch it,
//! applied in sequence order. Every acknowledged upload is at or below the head read first, so
//! a read after an acknowledgement includes it, whichever node took the upload and whichever
//! node serves the read. Tiles no upload changed since they were stored are served as stored.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use hrmap_core::{footprint_tiles, Tile, TileKey, Update};
use hrmap_proto::Bytes;

use super::partition::{bucket_of, mask_of};
use crate::error::{Result, ServerError};
use crate::residency::ReadPlanes;
use crate::state::{MapState, TileCell};
use crate::store::Store;

/// The tiles `keys` of `map` as of the log's head: unchanged stored tiles in `stored`, tiles
/// the log's suffix changed (or created) in `cells`; absent tiles in neither.
pub async fn read_planes(
    store: &Store,
    map: &Arc<MapState>,
    keys: &[TileKey],
) -> Result<ReadPlanes> {
    // In this order: the head (every acknowledged upload is at or below it), the buckets'
    // watermarks, then the tiles. A checkpoint committing meanwhile only makes the tiles read
    // newer than the watermarks say, which the per-tile version floor handles; read the other
    // way round, a tile from before a checkpoint would be taken to hold what it does not.
    let head = store.max_seq().await?;
    let buckets: HashSet<u32> = keys.iter().map(|k| bucket_of(map.id, *k)).collect();
    let watermarks: HashMap<u32, u64> = store
        .buckets()
        .await?
        .into_iter()
        .filter(|r| buckets.contains(&r.bucket))
        .map(|r| (r.bucket, r.checkpoint_seq.max(map.checkpoint_seq())))
        .collect();
    let stored = store.load_tiles_at(map.id, keys).await?;
    let versions: HashMap<TileKey, u64> = stored.iter().map(|(k, v, _)| (*k, *v)).collect();
    // Per tile, uploads at or below this are in its stored planes.
    let floor = |k: &TileKey| {
        let w = watermarks.get(&bucket_of(map.id, *k)).copied().unwrap_or(0);
        versions.get(k).copied().unwrap_or(0).max(w)
    };
    let from = keys.iter().map(floor).min().unwrap_or(head);
    let floors: HashMap<TileKey, u64> = keys.iter().map(|k| (*k, floor(k))).collect();
    let rows = if from < head {
        store
            .map_log_range(map.id, from, head, mask_of(buckets.iter().copied()))
            .await?
    } else {
        Vec::new()
    };
    let map = map.clone();
    let keys = keys.to_vec();
    tokio::task::spawn_blocking(move || apply_suffix(&map, &keys, stored, &floors, rows))
        .await
        .map_err(|e| ServerError::Serve(format!("a read failed: {e}")))?
}

fn apply_suffix(
    map: &MapState,
    keys: &[TileKey],
    stored: Vec<(TileKey, u64, Vec<u8>)>,
    floors: &HashMap<TileKey, u64>,
    rows: Vec<crate::store::LogRow>,
) -> Result<ReadPlanes> {
    let wanted: HashSet<TileKey> = keys.iter().copied().collect();
    // The suffix rows touching each wanted tile, in sequence order.
    let mut touching: HashMap<TileKey, Vec<usize>> = HashMap::new();
    let mut decoded: Vec<Option<Update>> = Vec::with_capacity(rows.len());
    for (n, row) in rows.iter().enumerate() {
        let mut used = false;
        // A window's tiles follow from its pose; a compact update's are in its payload.
        let update = if row.compact {
            Some(row.update()?)
        } else {
            None
        };
        let keys = match &update {
            Some(u) => u.tiles(),
            None => footprint_tiles(&row.pose),
        };
        for key in keys {
            if wanted.contains(&key) && row.seq > floors.get(&key).copied().unwrap_or(0) {
                touching.entry(key).or_default().push(n);
                used = true;
            }
        }
        decoded.push(match (used, update) {
            (false, _) => None,
            (true, Some(u)) => Some(u),
            (true, None) => Some(row.update()?),
        });
    }
    let mut planes = ReadPlanes {
        cells: HashMap::new(),
        stored: HashMap::new(),
    };
    let mut stored: HashMap<TileKey, (u64, Vec<u8>)> =
        stored.into_iter().map(|(k, v, z)| (k, (v, z))).collect();
    for key in keys {
        let Some(members) = touching.get(key) else {
            if let Some((version, zstd)) = stored.remove(key) {
                planes.stored.insert(*key, (version, Bytes::from(zstd)));
            }
            continue;
        };
        let (mut tile, mut version) = match stored.remove(key) {
            Some((version, zstd)) => (
                Tile::decode_zstd(&zstd).map_err(|e| {
                    ServerError::Corrupt(format!("map '{}' tile {key}: {e}", map.name))
                })?,
                version,
            ),
            None => (Tile::filled(map.policy.params.initial), 0),
        };
        crate::merge::apply_in_order(
            &mut tile,
            &mut version,
            *key,
            &map.lut,
            members.iter().map(|&n| {
                let update = decoded[n].as_ref().expect("decoded when it touches a tile");
                (rows[n].seq, update)
            }),
        );
        if version > 0 {
            let zstd = tile.encode_zstd(1);
            planes
                .cells
                .insert(*key, Arc::new(TileCell::stored(tile, version, zstd)));
        }
    }
    Ok(planes)
}

/// The cells of `keys` as of the log's head, decoded (for region reads); absent tiles left out.
pub async fn read_cells(
    store: &Store,
    map: &Arc<MapState>,
    keys: &[TileKey],
) -> Result<Vec<(TileKey, Arc<TileCell>)>> {
    let planes = read_planes(store, map, keys).await?;
    let name = map.name.clone();
    tokio::task::spawn_blocking(move || {
        let mut cells: Vec<(TileKey, Arc<TileCell>)> = planes.cells.into_iter().collect();
        for (key, (version, zstd)) in planes.stored {
            let tile = Tile::decode_zstd(&zstd)
                .map_err(|e| ServerError::Corrupt(format!("map '{name}' tile {key}: {e}")))?;
            cells.push((
                key,
                Arc::new(TileCell::stored(tile, version, zstd.to_vec())),
            ));
        }
        Ok(cells)
    })
    .await
    .map_err(|e| ServerError::Serve(format!("a read failed: {e}")))?
}
