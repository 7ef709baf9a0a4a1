//! Start-up: check that every map's checkpointed tiles decode, keep their keys (the tiles load
//! when needed, under the tile bound) and replay the uploads committed after its checkpoint,
//! so the map in memory is exactly the one the commit order defines. A map whose stored rows
//! do not decode is quarantined (reported and served as unavailable); the other maps are
//! served.

use std::sync::Arc;
use std::time::Duration;

use hrmap_core::{Tile, TileKey};

use crate::error::{Result, ServerError};
use crate::merge::{merge_batch, MergeItem};
use crate::residency;
use crate::state::{MapState, Registry, TileTable};
use crate::store::{MapRow, Store};

/// Uploads replayed per merge batch.
const REPLAY_BATCH: usize = 1024;

/// Loads one map; returns it and how many uploads were replayed. Its tiles stay in the store
/// until a replayed upload or a request needs them, and the replay merges under `max_tiles`
/// with the maps already loaded (`loaded`).
async fn load_map(
    store: &Store,
    row: &MapRow,
    workers: usize,
    max_tiles: usize,
    loaded: &[Arc<MapState>],
) -> Result<(Arc<MapState>, usize)> {
    let map = Arc::new(MapState::new(
        row.id,
        row.name.clone(),
        row.policy,
        TileTable::new(),
        0,
        0,
    ));
    map.set_cold(check_tiles(store, row, workers).await?);
    let mut maps = loaded.to_vec();
    maps.push(map.clone());
    let bound = residency::Bound {
        max_tiles,
        dirty: residency::Dirty::Write,
    };
    let pending = store.uploads_after(row.id, row.checkpoint_seq).await?;
    let replayed = pending.len();
    for chunk in pending.chunks(REPLAY_BATCH) {
        let items = chunk
            .iter()
            .map(|u| {
                Ok(MergeItem {
                    map: map.clone(),
                    update: u.update()?,
                    seq: u.seq,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        // On the blocking pool: start-up works on any runtime (a current-thread one too).
        residency::merge_bounded(
            store,
            &maps,
            items,
            bound,
            Duration::ZERO,
            &mut residency::EvictionWrites,
            move |chunk: &mut [MergeItem]| merge_batch(chunk, workers),
        )
        .await?;
    }
    let counts = store.map_counts(row.id).await?;
    map.set_counts(counts.uploads, counts.last_seq);
    map.set_checkpoint_seq(row.checkpoint_seq);
    map.set_compacted_seq(row.compacted_seq);
    Ok((map, replayed))
}

/// Stored tiles decoded at a time to check them.
const CHECK_CHUNK: usize = 256;

/// Decodes every stored tile of a map once, keeping none, so that a tile that does not decode
/// quarantines its map at start instead of failing a merge later (tiles are loaded when
/// needed, under the tile bound). On `workers` threads; returns the tiles' keys.
async fn check_tiles(store: &Store, row: &MapRow, workers: usize) -> Result<Vec<TileKey>> {
    let mut keys = Vec::new();
    store
        .check_tiles(row.id, CHECK_CHUNK, |tiles| {
            keys.extend(tiles.iter().map(|(key, _)| *key));
            let name = row.name.clone();
            async move {
                tokio::task::spawn_blocking(move || decode_all(&name, &tiles, workers))
                    .await
                    .map_err(|e| ServerError::Serve(format!("checking tiles failed: {e}")))?
            }
        })
        .await?;
    Ok(keys)
}

fn decode_all(map: &str, tiles: &[(TileKey, Vec<u8>)], workers: usize) -> Result<()> {
    let per = tiles.len().div_ceil(workers.max(1)).max(1);
    std::thread::scope(|scope| {
        let parts: Vec<_> = tiles
            .chunks(per)
            .map(|part| {
                scope.spawn(move || {
                    part.iter().try_for_each(|(key, zstd)| {
                        Tile::decode_zstd(zstd).map(drop).map_err(|e| {
                            ServerError::Corrupt(format!("map '{map}' tile {key}: {e}"))
                        })
                    })
                })
            })
            .collect();
        parts
            .into_iter()
            .try_for_each(|p| p.join().expect("a tile check panicked"))
    })
}

/// Loads every map into a registry; maps whose rows do not decode are quarantined. Database
/// errors (not decoding errors) fail the start.
pub async fn load_all(store: &Store, workers: usize, max_tiles: usize) -> Result<Registry> {
    let registry = Registry::default();
    for row in store.list_maps().await? {
        let row = match row {
            Ok(row) => row,
            Err(bad) => {
                quarantine(&registry, bad.name, bad.reason);
                continue;
            }
        };
        match load_map(store, &row, workers, max_tiles, &registry.all()).await {
            Ok((map, replayed)) => {
                tracing::info!(
                    map = %row.name,
                    tiles = map.tile_count(),
                    uploads = map.uploads(),
                    replayed,
                    "map loaded"
                );
                registry.insert(map);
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
