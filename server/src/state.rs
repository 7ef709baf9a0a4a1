//! In-memory state: the maps by name and each map's tiles (copy-on-write, so readers never wait
//! for a merge and a merge never waits for a reader).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock, RwLock, RwLockReadGuard};

use hrmap_core::{MergeLut, Policy, Tile, TileKey, TileSource};

use crate::error::{Result, ServerError};

/// zstd level for tiles on the wire and on disk.
const TILE_ZSTD_LEVEL: i32 = 1;

/// One version of a tile, immutable once published.
pub struct TileVersion {
    /// The planes.
    pub tile: Tile,
    /// Sequence number of the last upload merged into it.
    pub version: u64,
    zstd: OnceLock<Arc<Vec<u8>>>,
}

impl TileVersion {
    /// A published tile version.
    pub fn new(tile: Tile, version: u64) -> Self {
        Self {
            tile,
            version,
            zstd: OnceLock::new(),
        }
    }

    /// A version whose compressed form is already known (loaded from the database).
    pub fn with_zstd(tile: Tile, version: u64, zstd: Vec<u8>) -> Self {
        let v = Self::new(tile, version);
        let _ = v.zstd.set(Arc::new(zstd));
        v
    }

    /// The compressed planes, computed once per version.
    pub fn zstd(&self) -> Arc<Vec<u8>> {
        self.zstd
            .get_or_init(|| Arc::new(self.tile.encode_zstd(TILE_ZSTD_LEVEL)))
            .clone()
    }
}

/// A tile slot: the current version and the version last written to the database.
#[derive(Clone)]
pub struct TileSlot {
    /// Current version.
    pub current: Arc<TileVersion>,
    /// Version stored in the database (0 when never).
    pub persisted: u64,
}

/// The tiles of a map.
pub type TileTable = HashMap<TileKey, TileSlot>;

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
    pub fn new(id: i64, name: String, policy: Policy, tiles: TileTable, uploads: u64, last_seq: u64) -> Self {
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

    /// Read access to the tiles (hold briefly).
    pub fn tiles(&self) -> RwLockReadGuard<'_, TileTable> {
        self.tiles.read().unwrap_or_else(|e| e.into_inner())
    }

    /// The current version of a tile.
    pub fn tile(&self, key: TileKey) -> Option<Arc<TileVersion>> {
        self.tiles().get(&key).map(|s| s.current.clone())
    }

    /// Publishes new tile versions and counts the uploads they came from.
    pub fn publish(&self, versions: Vec<(TileKey, Arc<TileVersion>)>, uploads: u64, last_seq: u64) {
        {
            let mut tiles = self.tiles.write().unwrap_or_else(|e| e.into_inner());
            for (key, current) in versions {
                let persisted = tiles.get(&key).map_or(0, |s| s.persisted);
                tiles.insert(key, TileSlot { current, persisted });
            }
        }
        self.uploads.fetch_add(uploads, Ordering::Relaxed);
        self.last_seq.fetch_max(last_seq, Ordering::Release);
    }

    /// Tiles whose current version is not in the database.
    pub fn dirty_tiles(&self) -> Vec<(TileKey, Arc<TileVersion>)> {
        self.tiles()
            .iter()
            .filter(|(_, s)| s.current.version != s.persisted)
            .map(|(k, s)| (*k, s.current.clone()))
            .collect()
    }

    /// Records that `versions` are stored.
    pub fn mark_persisted(&self, versions: &[(TileKey, u64)]) {
        let mut tiles = self.tiles.write().unwrap_or_else(|e| e.into_inner());
        for (key, version) in versions {
            if let Some(slot) = tiles.get_mut(key) {
                slot.persisted = slot.persisted.max(*version);
            }
        }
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
        self.tiles().len()
    }
}

/// A read view of a map's tiles for the core's retrieval and region functions.
pub struct Snapshot<'a>(pub RwLockReadGuard<'a, TileTable>);

impl TileSource for Snapshot<'_> {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.0.get(&key).map(|s| &s.current.tile)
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

impl MapState {
    /// Sets the counters (after recovery, from the database).
    pub fn set_counts(&self, uploads: u64, last_seq: u64) {
        self.uploads.store(uploads, Ordering::Relaxed);
        self.last_seq.store(last_seq, Ordering::Release);
    }
}
