//! Bounded tile memory (`--tile-memory-mb`, on by default): merges run in chunks, and before
//! each the least recently used tiles are evicted (written to the store first when changed
//! since they were last stored, or, on a cluster node, only once a checkpoint stored them) so
//! that the chunk's tiles fit; evicted tiles are loaded again when a merge needs them. A read
//! of an evicted tile decodes it from the store without keeping it, so reads never grow the
//! memory. Merges and reads of evicted tiles are exact: a stored tile holds every upload merged
//! into it up to its version, and replay skips uploads at or below a tile's version.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::Duration;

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

/// Bytes of decoded uploads the queues keep under `--tile-memory-mb N`: an eighth of it (the
/// rest of the queued uploads wait with their payload alone).
pub fn max_decoded_bytes(memory_mb: u64) -> usize {
    usize::try_from(memory_mb.saturating_mul(1 << 20) / 8).unwrap_or(usize::MAX)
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

/// What eviction may do with a tile changed since it was stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dirty {
    /// Write it first (a single server: the merger is the only writer of tiles).
    Write,
    /// Keep it (a cluster node: tiles are written only by a fenced checkpoint).
    Keep,
}

/// Evicts the least recently used tiles of `maps` while more than `max_tiles` are in memory
/// (down to 7/8 of it); returns how many were evicted. Runs between merges (the merger is the
/// only writer of tiles).
pub async fn evict(
    store: &Store,
    maps: &[Arc<MapState>],
    max_tiles: usize,
    dirty: Dirty,
) -> Result<usize> {
    if resident_count(maps) <= max_tiles {
        return Ok(0);
    }
    let target = ((max_tiles as f64 * EVICT_TO) as usize).max(1);
    evict_to(store, maps, target, &HashSet::new(), dirty).await
}

fn resident_count(maps: &[Arc<MapState>]) -> usize {
    maps.iter().map(|m| m.resident_count()).sum()
}

/// Evicts the least recently used tiles of `maps` but those of `keep` until at most `target`
/// are in memory (fewer evicted where changed tiles are kept); returns how many were evicted.
async fn evict_to(
    store: &Store,
    maps: &[Arc<MapState>],
    target: usize,
    keep: &HashSet<(i64, TileKey)>,
    dirty: Dirty,
) -> Result<usize> {
    let mut resident: Vec<(u64, usize, TileKey, Arc<TileCell>)> = Vec::new();
    for (m, map) in maps.iter().enumerate() {
        for (key, cell) in map.resident() {
            if !keep.contains(&(map.id, key)) && (dirty == Dirty::Write || !cell.is_dirty()) {
                resident.push((cell.last_used(), m, key, cell));
            }
        }
    }
    let excess = resident_count(maps).saturating_sub(target);
    if excess == 0 || resident.is_empty() {
        return Ok(0);
    }
    resident.sort_unstable_by_key(|(used, ..)| *used);
    resident.truncate(excess);
    // Store the changed ones first, per map.
    let mut changed: HashMap<usize, Vec<(TileKey, Arc<TileCell>)>> = HashMap::new();
    for (_, m, key, cell) in &resident {
        if cell.is_dirty() {
            changed.entry(*m).or_default().push((*key, cell.clone()));
        }
    }
    for (m, cells) in changed {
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

/// A tile bound and what eviction may do under it.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    /// Most tiles in memory.
    pub max_tiles: usize,
    /// Changed tiles: written before they are evicted, or kept.
    pub dirty: Dirty,
}

impl Bound {
    /// Most distinct tiles one merge chunk reaches ([`chunks`]).
    pub fn chunk_tiles(&self) -> usize {
        (self.max_tiles / 2).max(1)
    }
}

/// The tiles a chunk of uploads reaches, and how many of them are not in memory (loaded or
/// created by its merge). The resident ones are marked used: the last to be evicted.
pub fn chunk_tiles(chunk: &[MergeItem]) -> (HashSet<(i64, TileKey)>, usize) {
    let mut keys: HashSet<(i64, TileKey)> = HashSet::new();
    let mut arriving = 0;
    for item in chunk {
        for key in item.update.tiles() {
            if keys.insert((item.map.id, key)) && item.map.tile(key).is_none() {
                arriving += 1;
            }
        }
    }
    (keys, arriving)
}

/// Whether `arriving` more tiles would take `maps` over `bound`.
pub fn needs_room(maps: &[Arc<MapState>], arriving: usize, bound: Bound) -> bool {
    resident_count(maps) + arriving > bound.max_tiles
}

/// Makes room for `arriving` tiles under `bound`: evicts least recently used tiles of `maps`,
/// never those of `keep`, down to 7/8 of the bound or lower where the arrivals need it (under
/// [`Dirty::Keep`] changed tiles stay, so less may be made); an eviction that fails to write
/// is logged and leaves its tiles in memory. Returns how many were evicted.
pub async fn make_room(
    store: &Store,
    maps: &[Arc<MapState>],
    keep: &HashSet<(i64, TileKey)>,
    arriving: usize,
    bound: Bound,
) -> usize {
    let target = ((bound.max_tiles as f64 * EVICT_TO) as usize)
        .min(bound.max_tiles.saturating_sub(arriving));
    match evict_to(store, maps, target, keep, bound.dirty).await {
        Ok(n) => n,
        Err(e) => {
            tracing::warn!(error = %e, "tile eviction failed");
            0
        }
    }
}

/// What [`merge_bounded`] does when evicting leaves too little room.
pub trait ShortOfRoom: Send {
    /// Stores changed tiles so that they may be evicted; whether it tried (room is then made
    /// again).
    fn store_changed(&mut self) -> impl std::future::Future<Output = bool> + Send;
}

/// Nothing more to do: changed tiles are written by eviction itself ([`Dirty::Write`]).
pub struct EvictionWrites;

impl ShortOfRoom for EvictionWrites {
    async fn store_changed(&mut self) -> bool {
        false
    }
}

/// Merges `items` (their maps among `maps`) under `bound`, in commit order: in [`chunks`], each
/// after room is made for the tiles it brings into memory ([`make_room`]) and its stored tiles
/// are loaded, so that a batch of scattered uploads never holds more than the bound (a single
/// upload reaching more tiles than half the bound is one chunk, over it). When eviction alone
/// leaves too little room (under [`Dirty::Keep`]), `room` may store changed tiles (a cluster
/// node's fenced checkpoint); room is then made again. `merge` merges one chunk (on the
/// blocking pool). Loading tiles is retried for `load_wait` (the database may be restarting).
/// Returns how many tiles were evicted.
pub async fn merge_bounded(
    store: &Store,
    maps: &[Arc<MapState>],
    items: Vec<MergeItem>,
    bound: Bound,
    load_wait: Duration,
    room: &mut impl ShortOfRoom,
    merge: impl Fn(&mut [MergeItem]) + Send + Sync + Clone + 'static,
) -> Result<usize> {
    let mut evicted = 0;
    for mut chunk in chunks(items, bound.chunk_tiles()) {
        let (keys, arriving) = chunk_tiles(&chunk);
        if needs_room(maps, arriving, bound) {
            evicted += make_room(store, maps, &keys, arriving, bound).await;
            if needs_room(maps, arriving, bound) && room.store_changed().await {
                evicted += make_room(store, maps, &keys, arriving, bound).await;
            }
        }
        crate::ingest::retry_for(load_wait, || load_for_merge(store, &chunk)).await?;
        let merge = merge.clone();
        tokio::task::spawn_blocking(move || merge(&mut chunk))
            .await
            .map_err(|e| ServerError::Serve(format!("a merge failed: {e}")))?;
    }
    Ok(evicted)
}

/// Splits `items` into commit order and runs whose distinct tiles number at most `limit` (an
/// item alone over it is a run of its own).
pub fn chunks(mut items: Vec<MergeItem>, limit: usize) -> Vec<Vec<MergeItem>> {
    items.sort_by_key(|item| item.seq);
    let mut out: Vec<Vec<MergeItem>> = Vec::new();
    let mut current: Vec<MergeItem> = Vec::new();
    let mut keys: HashSet<(i64, TileKey)> = HashSet::new();
    for item in items {
        let tiles: Vec<(i64, TileKey)> = item
            .update
            .tiles()
            .into_iter()
            .map(|k| (item.map.id, k))
            .collect();
        let new = tiles.iter().filter(|k| !keys.contains(k)).count();
        if !current.is_empty() && keys.len() + new > limit {
            out.push(std::mem::take(&mut current));
            keys.clear();
        }
        keys.extend(tiles);
        current.push(item);
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::{LocalRaster, Policy, Pose2, Update};

    fn item(map: &Arc<MapState>, seq: u64, x_m: f64) -> MergeItem {
        MergeItem {
            map: map.clone(),
            update: Update::Window {
                pose: Pose2::new(x_m, 0.0, 0.0).unwrap(),
                masks: LocalRaster::zeros().pixel_masks(),
                voter: hrmap_core::Voter::NONE,
            },
            seq,
        }
    }

    #[test]
    fn chunks_keep_commit_order_and_stay_within_their_tiles() {
        let map = Arc::new(MapState::new(
            1,
            "m".into(),
            Policy::default(),
            crate::state::TileTable::new(),
            0,
            0,
        ));
        // Windows 1 km apart reach disjoint tiles; the same pose twice reaches the same ones.
        let mut items: Vec<MergeItem> = (0..20)
            .map(|n| item(&map, 20 - n, 1000.0 * (n / 2) as f64))
            .collect();
        items.push(item(&map, 100, 1e6));
        let per_window = item(&map, 0, 0.0).update.tiles().len();
        assert!(per_window >= 1);
        let limit = 3 * per_window;
        let out = chunks(items, limit);
        assert!(!out.is_empty());
        let seqs: Vec<u64> = out.iter().flatten().map(|i| i.seq).collect();
        assert_eq!(seqs, (1..=20).chain([100]).collect::<Vec<_>>());
        for chunk in &out {
            let (keys, arriving) = chunk_tiles(chunk);
            assert!(!chunk.is_empty());
            assert!(keys.len() <= limit, "{} tiles over {limit}", keys.len());
            assert_eq!(arriving, keys.len(), "nothing is in memory");
        }
        // An item alone over the limit is a chunk of its own.
        let big = chunks(vec![item(&map, 1, 0.0), item(&map, 2, 5000.0)], 1);
        assert_eq!(big.iter().map(Vec::len).collect::<Vec<_>>(), [1, 1]);
    }
}
