//! Start-up: load every map's checkpointed tiles (under a tile bound, only their keys: the
//! tiles load when needed) and replay the uploads committed after its checkpoint, so the map
//! in memory is exactly the one the commit order defines. A map whose
//! stored rows do not decode is quarantined (reported and served as unavailable); the other
//! maps are served.

use std::sync::Arc;

use hrmap_core::Tile;

use crate::error::{Result, ServerError};
use crate::merge::{merge_batch, MergeItem};
use crate::residency;
use crate::state::{MapState, Registry, TileCell, TileTable};
use crate::store::{MapRow, Store};

/// Uploads replayed per merge batch.
const REPLAY_BATCH: usize = 1024;

/// Loads one map; returns it and how many uploads were replayed. Under a tile bound
/// (`max_tiles`) its tiles stay in the store until a replayed upload or a request needs them.
pub async fn load_map(
    store: &Store,
    row: &MapRow,
    workers: usize,
    max_tiles: Option<usize>,
) -> Result<(Arc<MapState>, usize)> {
    let mut tiles = TileTable::new();
    if max_tiles.is_none() {
        for (key, version, zstd) in store.load_tiles(row.id).await? {
            let tile = Tile::decode_zstd(&zstd)
                .map_err(|e| ServerError::Corrupt(format!("map '{}' tile {key}: {e}", row.name)))?;
            tiles.insert(key, Arc::new(TileCell::stored(tile, version, zstd)));
        }
    }
    let map = Arc::new(MapState::new(
        row.id,
        row.name.clone(),
        row.policy,
        tiles,
        0,
        0,
    ));
    if max_tiles.is_some() {
        map.set_cold(store.tile_keys(row.id).await?);
    }
    let pending = store.uploads_after(row.id, row.checkpoint_seq).await?;
    let replayed = pending.len();
    for chunk in pending.chunks(REPLAY_BATCH) {
        let mut items = chunk
            .iter()
            .map(|u| {
                Ok(MergeItem {
                    map: map.clone(),
                    update: u.update()?,
                    seq: u.seq,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        if max_tiles.is_some() {
            residency::load_for_merge(store, &items).await?;
        }
        // On the blocking pool: start-up works on any runtime (a current-thread one too).
        tokio::task::spawn_blocking(move || merge_batch(&mut items, workers))
            .await
            .map_err(|e| ServerError::Serve(format!("replay merge failed: {e}")))?;
        if let Some(max) = max_tiles {
            residency::evict(store, std::slice::from_ref(&map), max).await?;
        }
    }
    let counts = store.map_counts(row.id).await?;
    map.set_counts(counts.uploads, counts.last_seq);
    map.set_checkpoint_seq(row.checkpoint_seq);
    map.set_compacted_seq(row.compacted_seq);
    Ok((map, replayed))
}

/// Loads every map into a registry; maps whose rows do not decode are quarantined. Database
/// errors (not decoding errors) fail the start.
pub async fn load_all(store: &Store, workers: usize, max_tiles: Option<usize>) -> Result<Registry> {
    let registry = Registry::default();
    for row in store.list_maps().await? {
        let row = match row {
            Ok(row) => row,
            Err(bad) => {
                quarantine(&registry, bad.name, bad.reason);
                continue;
            }
        };
        match load_map(store, &row, workers, max_tiles).await {
            Ok((map, replayed)) => {
                tracing::info!(
                    map = %row.name,
                    tiles = map.tile_count(),
                    uploads = map.uploads(),
                    replayed,
                    "map loaded"
                );
                registry.insert(map);
                if let Some(max) = max_tiles {
                    residency::evict(store, &registry.all(), max).await?;
                }
            }
            Err(ServerError::Corrupt(reason)) => quarantine(&registry, row.name, reason),
            Err(ServerError::Core(e)) => quarantine(&registry, row.name, e.to_string()),
            Err(e) => return Err(e),
        }
    }
    Ok(registry)
}

fn quarantine(registry: &Registry, name: String, reason: String) {
    tracing::error!(map = %name, %reason, "map quarantined: its stored rows do not decode; the other maps are served");
    registry.quarantine(name, reason);
}
