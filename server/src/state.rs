//! In-memory state: the maps by name (and the quarantined ones, with why), each map's tiles
//! (updated in place by the merger under a per-tile lock; readers lock a tile only to copy or
//! compress it), the keys of its tiles that are only in the store (evicted under a tile memory
//! bound, see `residency`) and the tiles changed since the last checkpoint.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::AtomicBool;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, RwLock, RwLockReadGuard, RwLockWriteGuard};

use hrmap_core::{MergeLut, Policy, Tile, TileKey, TileSource};
use hrmap_proto::Bytes;

use crate::error::{Result, ServerError};

/// zstd level for tiles on the wire and on disk.
const TILE_ZSTD_LEVEL: i32 = 1;

/// A tile's planes and version (the sequence number of the last upload merged into it).
pub struct TileData {
    /// The planes.
    pub tile: Tile,
    /// Version; 0 for a tile never updated.
    pub version: u64,
}

/// One tile in memory. The merger updates it in place under the write lock (no copy per
/// batch); readers hold the read lock only to copy or compress it. The compressed form is
/// cached per version.
pub struct TileCell {
    data: RwLock<TileData>,
    zstd: Mutex<Option<(u64, Bytes)>>,
    persisted: AtomicU64,
    /// When the tile was last used ([`CLOCK`]): the eviction order.
    last_used: AtomicU64,
}

/// A counter of tile uses, for least-recently-used eviction.
static CLOCK: AtomicU64 = AtomicU64::new(0);

impl TileCell {
    fn new(tile: Tile, version: u64, zstd: Option<Vec<u8>>, persisted: u64) -> Self {
        Self {
            data: RwLock::new(TileData { tile, version }),
            zstd: Mutex::new(zstd.map(|z| (version, Bytes::from(z)))),
            persisted: AtomicU64::new(persisted),
            last_used: AtomicU64::new(CLOCK.fetch_add(1, Ordering::Relaxed)),
        }
    }

    /// Records a use of the tile.
    pub fn touch(&self) {
        self.last_used
            .store(CLOCK.fetch_add(1, Ordering::Relaxed), Ordering::Relaxed);
    }

    /// When the tile was last used (larger is more recent).
    pub fn last_used(&self) -> u64 {
        self.last_used.load(Ordering::Relaxed)
    }

    /// A tile loaded from the database (already compressed and stored).
    pub fn stored(tile: Tile, version: u64, zstd: Vec<u8>) -> Self {
        Self::new(tile, version, Some(zstd), version)
    }

    /// Shared access to the planes.
    pub fn read(&self) -> RwLockReadGuard<'_, TileData> {
        self.data.read().unwrap_or_else(|e| e.into_inner())
    }

    /// Exclusive access to the planes (the merger).
    pub fn write(&self) -> RwLockWriteGuard<'_, TileData> {
        self.data.write().unwrap_or_else(|e| e.into_inner())
    }

    /// The current version.
    pub fn version(&self) -> u64 {
        self.read().version
    }

    /// The compressed planes and their version, compressed at most once per version.
    pub fn zstd(&self) -> (u64, Bytes) {
        let data = self.read();
        let version = data.version;
        if let Some((v, z)) = self.zstd.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            if *v == version {
                return (version, z.clone());
            }
        }
        let z = Bytes::from(data.tile.encode_zstd(TILE_ZSTD_LEVEL));
        drop(data);
        *self.zstd.lock().unwrap_or_else(|e| e.into_inner()) = Some((version, z.clone()));
        (version, z)
    }

    /// Whether the current version is not in the database.
    pub fn is_dirty(&self) -> bool {
        self.version() != self.persisted.load(Ordering::Acquire)
    }

    /// Records that `version` is stored.
    pub fn mark_persisted(&self, version: u64) {
        self.persisted.fetch_max(version, Ordering::AcqRel);
    }
}

/// The tiles of a map.
pub type TileTable = HashMap<TileKey, Arc<TileCell>>;

/// One map in memory.
pub struct MapState {
    /// Database id.
    pub id: i64,
    /// Name.
    pub name: String,
    /// Policy.
    pub policy: Policy,
    /// The policy compiled for the merge kernel.
    pub lut: MergeLut,
    tiles: RwLock<TileTable>,
    /// Tiles in the store that are not in memory (evicted, or not loaded yet).
    cold: Mutex<HashSet<TileKey>>,
    /// Tiles merged into since the checkpoint last took them.
    dirty: Mutex<HashSet<TileKey>>,
    uploads: AtomicU64,
    last_seq: AtomicU64,
    checkpoint_seq: AtomicU64,
    compacted_seq: AtomicU64,
    /// Whether the map is in its registry's change queue.
    queued: AtomicBool,
    /// The change queue of the registry holding the map (set when it is inserted).
    changes: OnceLock<Arc<ChangedMaps>>,
}

impl MapState {
    /// A map with the given tiles and counters.
    pub fn new(
        id: i64,
        name: String,
        policy: Policy,
        tiles: TileTable,
        uploads: u64,
        last_seq: u64,
    ) -> Self {
        Self {
            id,
            name,
            lut: policy.lut(),
            policy,
            tiles: RwLock::new(tiles),
            cold: Mutex::new(HashSet::new()),
            dirty: Mutex::new(HashSet::new()),
            uploads: AtomicU64::new(uploads),
            last_seq: AtomicU64::new(last_seq),
            checkpoint_seq: AtomicU64::new(0),
            compacted_seq: AtomicU64::new(0),
            queued: AtomicBool::new(false),
            changes: OnceLock::new(),
        }
    }

    /// Records that tile `key` changed (after the merger wrote it) and queues the map for the
    /// next checkpoint.
    pub fn mark_dirty(self: &Arc<Self>, key: TileKey) {
        self.dirty
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key);
        self.enqueue();
    }

    /// Queues the map for the next checkpoint (once; the checkpoint takes it off the queue).
    pub fn enqueue(self: &Arc<Self>) {
        if let Some(queue) = self.changes.get() {
            if !self.queued.swap(true, Ordering::AcqRel) {
                queue.push(self.clone());
            }
        }
    }

    /// Takes the tiles changed since the last call (the checkpoint's work list).
    pub fn take_dirty(&self) -> Vec<TileKey> {
        let mut dirty = self.dirty.lock().unwrap_or_else(|e| e.into_inner());
        dirty.drain().collect()
    }

    /// Gives back tiles a failed checkpoint did not store.
    pub fn restore_dirty(&self, keys: impl IntoIterator<Item = TileKey>) {
        self.dirty
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .extend(keys);
    }

    /// The stored checkpoint watermark (every stored tile includes the uploads up to it).
    pub fn checkpoint_seq(&self) -> u64 {
        self.checkpoint_seq.load(Ordering::Acquire)
    }

    /// Records a stored checkpoint watermark.
    pub fn set_checkpoint_seq(&self, seq: u64) {
        self.checkpoint_seq.fetch_max(seq, Ordering::AcqRel);
    }

    /// Uploads up to this sequence number have had their rasters emptied.
    pub fn compacted_seq(&self) -> u64 {
        self.compacted_seq.load(Ordering::Acquire)
    }

    /// Records a compaction up to `seq`.
    pub fn set_compacted_seq(&self, seq: u64) {
        self.compacted_seq.fetch_max(seq, Ordering::AcqRel);
    }

    fn table(&self) -> RwLockReadGuard<'_, TileTable> {
        self.tiles.read().unwrap_or_else(|e| e.into_inner())
    }

    /// A tile in memory, when it is.
    pub fn tile(&self, key: TileKey) -> Option<Arc<TileCell>> {
        let cell = self.table().get(&key).cloned();
        if let Some(c) = &cell {
            c.touch();
        }
        cell
    }

    /// A tile, created at the initial value when absent (for the merger, which has loaded the
    /// cold tiles it needs first: `residency::load_for_merge`).
    pub fn tile_or_insert(&self, key: TileKey) -> Arc<TileCell> {
        if let Some(cell) = self.tile(key) {
            return cell;
        }
        debug_assert!(
            !self.is_cold(key),
            "tile {key} is in the store: load it before merging into it"
        );
        let mut table = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        table
            .entry(key)
            .or_insert_with(|| {
                Arc::new(TileCell::new(
                    Tile::filled(self.policy.params.initial),
                    0,
                    None,
                    0,
                ))
            })
            .clone()
    }

    /// Removes a tile the merger created but no upload touched.
    pub fn remove_if_untouched(&self, key: TileKey) {
        let mut table = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        if table.get(&key).is_some_and(|c| c.version() == 0) {
            table.remove(&key);
        }
    }

    fn cold_set(&self) -> std::sync::MutexGuard<'_, HashSet<TileKey>> {
        self.cold.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether any of its tiles is in the store and not in memory (under a tile bound, or
    /// after an import).
    pub fn has_cold(&self) -> bool {
        !self.cold_set().is_empty()
    }

    /// Whether tile `key` is in the store and not in memory.
    pub fn is_cold(&self, key: TileKey) -> bool {
        self.cold_set().contains(&key)
    }

    /// Records tiles that are in the store and not in memory (at start, under a bound).
    pub fn set_cold(&self, keys: impl IntoIterator<Item = TileKey>) {
        self.cold_set().extend(keys);
    }

    /// Which of `keys` are in the store and not in memory.
    pub fn cold_keys(&self, keys: &[TileKey]) -> Vec<TileKey> {
        let cold = self.cold_set();
        keys.iter().copied().filter(|k| cold.contains(k)).collect()
    }

    /// Puts a tile loaded from the store back in memory (unless it is there already).
    pub fn insert_loaded(&self, key: TileKey, cell: TileCell) {
        let mut table = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        table.entry(key).or_insert_with(|| Arc::new(cell));
        self.cold_set().remove(&key);
    }

    /// Drops tile `key` from memory if it is still `cell` and its version is stored; the key
    /// is recorded as cold first, so a reader that misses it in memory finds it in the store.
    /// Returns whether it was dropped.
    pub fn evict(&self, key: TileKey, cell: &Arc<TileCell>) -> bool {
        let mut table = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        let same = table.get(&key).is_some_and(|c| Arc::ptr_eq(c, cell));
        if !same || cell.is_dirty() || cell.version() == 0 {
            return false;
        }
        self.cold_set().insert(key);
        table.remove(&key);
        true
    }

    /// Forgets every tile `drop(key)` selects: in memory, only in the store, or changed since
    /// the last checkpoint (a cluster node giving up a bucket: the next owner rebuilds them
    /// from the store and the log). Returns how many were in memory.
    pub fn drop_tiles_where(&self, drop: impl Fn(TileKey) -> bool) -> usize {
        let mut table = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        let before = table.len();
        table.retain(|k, _| !drop(*k));
        let dropped = before - table.len();
        self.cold_set().retain(|k| !drop(*k));
        self.dirty
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .retain(|k| !drop(*k));
        dropped
    }

    /// The tiles in memory.
    pub fn resident(&self) -> Vec<(TileKey, Arc<TileCell>)> {
        self.table().iter().map(|(k, c)| (*k, c.clone())).collect()
    }

    /// Number of tiles in memory.
    pub fn resident_count(&self) -> usize {
        self.table().len()
    }

    /// Counts uploads merged (and queues the map: its checkpoint can advance).
    pub fn count_uploads(self: &Arc<Self>, uploads: u64, last_seq: u64) {
        self.uploads.fetch_add(uploads, Ordering::Relaxed);
        self.last_seq.fetch_max(last_seq, Ordering::Release);
        self.enqueue();
    }

    /// The cells of `keys` that are in memory.
    pub fn cells(&self, keys: impl IntoIterator<Item = TileKey>) -> Vec<(TileKey, Arc<TileCell>)> {
        let table = self.table();
        keys.into_iter()
            .filter_map(|k| {
                table.get(&k).map(|c| {
                    c.touch();
                    (k, c.clone())
                })
            })
            .collect()
    }

    /// The cells of `keys` that are in memory, not marked used (a checkpoint's look).
    pub fn peek_cells(
        &self,
        keys: impl IntoIterator<Item = TileKey>,
    ) -> Vec<(TileKey, Arc<TileCell>)> {
        let table = self.table();
        keys.into_iter()
            .filter_map(|k| table.get(&k).map(|c| (k, c.clone())))
            .collect()
    }

    /// Uploads applied.
    pub fn uploads(&self) -> u64 {
        self.uploads.load(Ordering::Relaxed)
    }

    /// Sequence number of the last upload applied.
    pub fn last_seq(&self) -> u64 {
        self.last_seq.load(Ordering::Acquire)
    }

    /// Number of tiles of the map, in memory and only in the store.
    pub fn tile_count(&self) -> usize {
        let table = self.table();
        table.len()
            + self
                .cold_set()
                .iter()
                .filter(|k| !table.contains_key(k))
                .count()
    }

    /// Sets the counters (after recovery, from the database).
    pub fn set_counts(&self, uploads: u64, last_seq: u64) {
        self.uploads.store(uploads, Ordering::Relaxed);
        self.last_seq.store(last_seq, Ordering::Release);
    }
}

/// Read locks on a set of tiles, for the core's retrieval and region functions.
pub struct Snapshot<'a> {
    guards: HashMap<TileKey, RwLockReadGuard<'a, TileData>>,
}

impl<'a> Snapshot<'a> {
    /// Read-locks `cells`.
    pub fn new(cells: &'a [(TileKey, Arc<TileCell>)]) -> Self {
        Self {
            guards: cells.iter().map(|(k, c)| (*k, c.read())).collect(),
        }
    }
}

impl TileSource for Snapshot<'_> {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.guards.get(&key).map(|g| &g.tile)
    }
}

/// The maps changed since the checkpoint last looked: its whole work list, so that checkpoints
/// cost nothing for maps that did not change.
#[derive(Default)]
pub struct ChangedMaps(Mutex<Vec<Arc<MapState>>>);

impl ChangedMaps {
    fn push(&self, map: Arc<MapState>) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(map);
    }
}

/// All maps by name, and the quarantined ones (stored rows that did not decode at start) with
/// the reason.
#[derive(Default)]
pub struct Registry {
    maps: RwLock<HashMap<String, Arc<MapState>>>,
    quarantined: RwLock<HashMap<String, String>>,
    changed: Arc<ChangedMaps>,
}

impl Registry {
    /// The map called `name`; a quarantined map is an error saying why.
    pub fn get(&self, name: &str) -> Result<Arc<MapState>> {
        if let Some(m) = self
            .maps
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
        {
            return Ok(m.clone());
        }
        match self
            .quarantined
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
        {
            Some(reason) => Err(ServerError::MapQuarantined {
                name: name.to_owned(),
                reason: reason.clone(),
            }),
            None => Err(ServerError::MapNotFound(name.to_owned())),
        }
    }

    /// Whether a map (served or quarantined) has this name.
    pub fn contains(&self, name: &str) -> bool {
        !matches!(self.get(name), Err(ServerError::MapNotFound(_)))
    }

    /// Maps served and quarantined.
    pub fn count(&self) -> usize {
        self.maps.read().unwrap_or_else(|e| e.into_inner()).len()
            + self
                .quarantined
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .len()
    }

    /// Quarantines the map `name` (it is not served).
    pub fn quarantine(&self, name: String, reason: String) {
        self.quarantined
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name, reason);
    }

    /// The quarantined maps with their reasons, by name.
    pub fn quarantined(&self) -> Vec<(String, String)> {
        let mut out: Vec<_> = self
            .quarantined
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(n, r)| (n.clone(), r.clone()))
            .collect();
        out.sort();
        out
    }

    /// Adds a map; it is queued once, so the first checkpoint looks at it (recovery may have
    /// replayed uploads into it, or its upload log may be due for compaction).
    pub fn insert(&self, map: Arc<MapState>) {
        let _ = map.changes.set(self.changed.clone());
        map.enqueue();
        self.maps
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(map.name.clone(), map);
    }

    /// Takes the maps queued since the last call, ordered by id. Each is off the queue before
    /// its state is read, so a merge that follows queues it again.
    pub fn take_changed(&self) -> Vec<Arc<MapState>> {
        let mut maps =
            std::mem::take(&mut *self.changed.0.lock().unwrap_or_else(|e| e.into_inner()));
        for m in &maps {
            m.queued.store(false, Ordering::Release);
        }
        maps.sort_by_key(|m| m.id);
        maps
    }

    /// All maps, ordered by id.
    pub fn all(&self) -> Vec<Arc<MapState>> {
        let mut maps: Vec<_> = self
            .maps
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .cloned()
            .collect();
        maps.sort_by_key(|m| m.id);
        maps
    }
}
