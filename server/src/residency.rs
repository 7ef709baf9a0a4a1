//! Bounded tile memory (`--tile-memory-mb`): between merge batches at most a number of decoded
//! tiles stay in memory; beyond it the least recently used are evicted (written to the store
//! first when changed since they were last stored) and loaded again when a merge needs them.
//! A read of an evicted tile decodes it from the store without keeping it, so reads never grow
//! the memory. Merges and reads of evicted tiles are exact: a stored tile holds every upload
//! merged into it up to its version, and replay skips uploads at or below a tile's version.

use std::collections::HashMap;
use std::sync::Arc;

use hrmap_core::{Tile, TileKey, TILE_BYTES};
use hrmap_proto::Bytes;

use crate::checkpoint::{encode_cells, write_encoded};
use crate::error::{Result, ServerError};
use crate::merge::MergeItem;
use crate::state::{MapState, TileCell};
use crate::store::Store;

/// Fewest tiles a bound keeps in memory (a batch touches up to 4 tiles per upload; below this
/// the bound would mostly evict what the next batch loads again).
pub const MIN_RESIDENT_TILES: usize = 16;

/// Eviction goes down to this fraction of the bound, so that it runs in bursts, not per batch.
const EVICT_TO: f64 = 0.875;

/// The tile bound of `--tile-memory-mb N`, in tiles (decoded planes, 192 KiB each).
pub fn max_tiles(memory_mb: u64) -> usize {
    (((memory_mb as u128) << 20) / TILE_BYTES as u128)
        .min(usize::MAX as u128)
        .max(MIN_RESIDENT_TILES as u128) as usize
}

/// Decodes stored tiles (on the blocking pool).
async fn decode(
    map: &MapState,
    rows: Vec<(TileKey, u64, Vec<u8>)>,
) -> Result<Vec<(TileKey, TileCell)>> {
    let name = map.name.clone();
    tokio::task::spawn_blocking(move || {
        rows.into_iter()
            .map(|(key, version, zstd)| {
                let tile = Tile::decode_zstd(&zstd)
                    .map_err(|e| ServerError::Corrupt(format!("map '{name}' tile {key}: {e}")))?;
                Ok((key, TileCell::stored(tile, version, zstd)))
            })
            .collect()
    })
    .await
    .map_err(|e| ServerError::Serve(format!("tile decoding failed: {e}")))?
}

/// Loads into memory the tiles among `keys` that are only in the store.
pub async fn load_cold(store: &Store, map: &MapState, keys: &[TileKey]) -> Result<()> {
    let cold = map.cold_keys(keys);
    if cold.is_empty() {
        return Ok(());
    }
    let rows = store.load_tiles_at(map.id, &cold).await?;
    for (key, cell) in decode(map, rows).await? {
        map.insert_loaded(key, cell);
    }
    Ok(())
}

/// Loads the tiles that `items` will merge into and that are only in the store.
pub async fn load_for_merge(store: &Store, items: &[MergeItem]) -> Result<()> {
    let mut by_map: HashMap<i64, (Arc<MapState>, Vec<TileKey>)> = HashMap::new();
    for item in items {
        let (_, keys) = by_map
            .entry(item.map.id)
            .or_insert_with(|| (item.map.clone(), Vec::new()));
        keys.extend(item.update.tiles());
    }
    for (map, mut keys) in by_map.into_values() {
        keys.sort_unstable_by_key(|k| (k.tx, k.ty));
        keys.dedup();
        load_cold(store, &map, &keys).await?;
    }
    Ok(())
}

/// The cells of `keys` in memory, and the keys of those only in the store. A tile moving
/// between the two while this runs is found on one side: a load puts the tile in memory before
/// it leaves the cold set, an eviction puts the key in the cold set before the tile leaves
/// memory, and a key missed in memory and not cold is looked up in memory again.
fn split(map: &MapState, keys: &[TileKey]) -> (Vec<(TileKey, Arc<TileCell>)>, Vec<TileKey>) {
    let mut cells = map.cells(keys.iter().copied());
    let missing: Vec<TileKey> = keys
        .iter()
        .copied()
        .filter(|k| !cells.iter().any(|(c, _)| c == k))
        .collect();
    let cold = map.cold_keys(&missing);
    cells.extend(map.cells(missing.into_iter().filter(|k| !cold.contains(k))));
    (cells, cold)
}

/// The cells of `keys` for a read: those in memory, and those only in the store decoded for
/// this read alone (not kept). Absent tiles are left out.
pub async fn read_cells(
    store: &Store,
    map: &MapState,
    keys: &[TileKey],
) -> Result<Vec<(TileKey, Arc<TileCell>)>> {
    let (mut cells, cold) = split(map, keys);
    if !cold.is_empty() {
        let rows = store.load_tiles_at(map.id, &cold).await?;
        cells.extend(
            decode(map, rows)
                .await?
                .into_iter()
                .map(|(k, c)| (k, Arc::new(c))),
        );
    }
    Ok(cells)
}

/// For a tile read: the cells of `keys` in memory, and the stored `(version, zstd planes)` of
/// those only in the store (served as stored, without decoding).
pub async fn read_planes(store: &Store, map: &MapState, keys: &[TileKey]) -> Result<ReadPlanes> {
    let (cells, cold) = split(map, keys);
    let stored = if cold.is_empty() {
        HashMap::new()
    } else {
        store
            .load_tiles_at(map.id, &cold)
            .await?
            .into_iter()
            .map(|(k, v, z)| (k, (v, Bytes::from(z))))
            .collect()
    };
    Ok(ReadPlanes {
        cells: cells.into_iter().collect(),
        stored,
    })
}

/// What [`read_planes`] found.
pub struct ReadPlanes {
    /// Tiles in memory.
    pub cells: HashMap<TileKey, Arc<TileCell>>,
    /// Tiles only in the store: version and zstd planes.
    pub stored: HashMap<TileKey, (u64, Bytes)>,
}

/// Evicts the least recently used tiles of `maps` while more than `max_tiles` are in memory
/// (down to 7/8 of it), writing first those changed since they were stored; returns how many
/// were evicted. Runs between merges (the merger is the only writer of tiles).
pub async fn evict(store: &Store, maps: &[Arc<MapState>], max_tiles: usize) -> Result<usize> {
    if maps.iter().map(|m| m.resident_count()).sum::<usize>() <= max_tiles {
        return Ok(0);
    }
    let mut resident: Vec<(u64, usize, TileKey, Arc<TileCell>)> = Vec::new();
    for (m, map) in maps.iter().enumerate() {
        for (key, cell) in map.resident() {
            resident.push((cell.last_used(), m, key, cell));
        }
    }
    if resident.len() <= max_tiles {
        return Ok(0);
    }
    let target = ((max_tiles as f64 * EVICT_TO) as usize).max(1);
    resident.sort_unstable_by_key(|(used, ..)| *used);
    resident.truncate(resident.len() - target);
    // Store the changed ones first, per map.
    let mut dirty: HashMap<usize, Vec<(TileKey, Arc<TileCell>)>> = HashMap::new();
    for (_, m, key, cell) in &resident {
        if cell.is_dirty() {
            dirty.entry(*m).or_default().push((*key, cell.clone()));
        }
    }
    for (m, cells) in dirty {
        let encoded = tokio::task::spawn_blocking(move || encode_cells(cells))
            .await
            .map_err(|e| ServerError::Serve(format!("tile encoding failed: {e}")))?;
        write_encoded(store, maps[m].id, &encoded).await?;
    }
    Ok(resident
        .iter()
        .filter(|(_, m, key, cell)| maps[*m].evict(*key, cell))
        .count())
}
