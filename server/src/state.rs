//! In-memory state: the maps by name and each map's tiles (copy-on-write, so readers never wait
//! for a merge and a merge never waits for a reader).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock, RwLockReadGuard, RwLockWriteGuard};

use hrmap_core::{MergeLut, Policy, Tile, TileKey, TileSource};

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
    zstd: Mutex<Option<(u64, Arc<Vec<u8>>)>>,
    persisted: AtomicU64,
}

impl TileCell {
    fn new(tile: Tile, version: u64, zstd: Option<Vec<u8>>, persisted: u64) -> Self {
        Self {
            data: RwLock::new(TileData { tile, version }),
            zstd: Mutex::new(zstd.map(|z| (version, Arc::new(z)))),
            persisted: AtomicU64::new(persisted),
        }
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
    pub fn zstd(&self) -> (u64, Arc<Vec<u8>>) {
        let data = self.read();
        let version = data.version;
        if let Some((v, z)) = self.zstd.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            if *v == version {
                return (version, z.clone());
            }
        }
        let z = Arc::new(data.tile.encode_zstd(TILE_ZSTD_LEVEL));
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
    uploads: AtomicU64,
    last_seq: AtomicU64,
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
            uploads: AtomicU64::new(uploads),
            last_seq: AtomicU64::new(last_seq),
        }
    }

    fn table(&self) -> RwLockReadGuard<'_, TileTable> {
        self.tiles.read().unwrap_or_else(|e| e.into_inner())
    }

    /// A tile, when it exists.
    pub fn tile(&self, key: TileKey) -> Option<Arc<TileCell>> {
        self.table().get(&key).cloned()
    }

    /// A tile, created at the initial value when absent (for the merger).
    pub fn tile_or_insert(&self, key: TileKey) -> Arc<TileCell> {
        if let Some(cell) = self.tile(key) {
            return cell;
        }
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

    /// Counts uploads merged.
    pub fn count_uploads(&self, uploads: u64, last_seq: u64) {
        self.uploads.fetch_add(uploads, Ordering::Relaxed);
        self.last_seq.fetch_max(last_seq, Ordering::Release);
    }

    /// Tiles whose current version is not in the database.
    pub fn dirty_tiles(&self) -> Vec<(TileKey, Arc<TileCell>)> {
        self.table()
            .iter()
            .filter(|(_, c)| c.is_dirty())
            .map(|(k, c)| (*k, c.clone()))
            .collect()
    }

    /// The cells of `keys` that exist.
    pub fn cells(&self, keys: impl IntoIterator<Item = TileKey>) -> Vec<(TileKey, Arc<TileCell>)> {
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

    /// Number of tiles in memory.
    pub fn tile_count(&self) -> usize {
        self.table().len()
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

/// All maps by name.
#[derive(Default)]
pub struct Registry {
    maps: RwLock<HashMap<String, Arc<MapState>>>,
}

impl Registry {
    /// The map called `name`.
    pub fn get(&self, name: &str) -> Result<Arc<MapState>> {
        self.maps
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
            .cloned()
            .ok_or_else(|| ServerError::MapNotFound(name.to_owned()))
    }

    /// Adds a map.
    pub fn insert(&self, map: Arc<MapState>) {
        self.maps
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(map.name.clone(), map);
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
