//! Start-up: load every map's checkpointed tiles and replay the uploads committed after its
//! checkpoint, so the map in memory is exactly the one the commit order defines.

use std::sync::Arc;

use hrmap_core::{decode_raster_payload, PixelMasks, Tile};

use crate::error::{Result, ServerError};
use crate::merge::{merge_batch, MergeItem};
use crate::state::{MapState, Registry, TileCell, TileTable};
use crate::store::{MapRow, Store};

/// Uploads replayed per merge batch.
const REPLAY_BATCH: usize = 1024;

/// Loads one map; returns it and how many uploads were replayed.
pub async fn load_map(
    store: &Store,
    row: &MapRow,
    workers: usize,
) -> Result<(Arc<MapState>, usize)> {
    let mut tiles = TileTable::new();
    for (key, version, zstd) in store.load_tiles(row.id).await? {
        let tile = Tile::decode_zstd(&zstd)
            .map_err(|e| ServerError::Corrupt(format!("map '{}' tile {key}: {e}", row.name)))?;
        tiles.insert(key, Arc::new(TileCell::stored(tile, version, zstd)));
    }
    let map = Arc::new(MapState::new(
        row.id,
        row.name.clone(),
        row.policy,
        tiles,
        0,
        0,
    ));
    let pending = store.uploads_after(row.id, row.checkpoint_seq).await?;
    let replayed = pending.len();
    for chunk in pending.chunks(REPLAY_BATCH) {
        let mut items = chunk
            .iter()
            .map(|u| {
                let bits = decode_raster_payload(&u.raster, u.raster_zstd)
                    .map_err(|e| ServerError::Corrupt(format!("upload {}: {e}", u.seq)))?;
                Ok(MergeItem {
                    map: map.clone(),
                    pose: u.pose,
                    masks: PixelMasks::from_packed(&bits)?,
                    seq: u.seq,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        tokio::task::block_in_place(|| merge_batch(&mut items, workers));
    }
    let counts = store.map_counts(row.id).await?;
    map.set_counts(counts.uploads, counts.last_seq);
    Ok((map, replayed))
}

/// Loads every map into a registry.
pub async fn load_all(store: &Store, workers: usize) -> Result<Registry> {
    let registry = Registry::default();
    for row in store.list_maps().await? {
        let (map, replayed) = load_map(store, &row, workers).await?;
        tracing::info!(
            map = %row.name,
            tiles = map.tile_count(),
            uploads = map.uploads(),
            replayed,
            "map loaded"
        );
        registry.insert(map);
    }
    Ok(registry)
}
