//! An in-memory tiled map: the reference for tests and benches, and the shape the server and
//! the client cache follow.

use std::collections::HashMap;

use crate::{
    footprint_tiles, merge_into_tile, read_region, retrieve_local, CoreError, LocalValues,
    MergeLut, PixelMasks, Policy, Pose2, Tile, TileKey, TileSource, Update, Voter,
};

/// A sparse, unbounded map of tiles with versions (the sequence number of the last upload that
/// updated each tile).
pub struct TileMap {
    policy: Policy,
    lut: MergeLut,
    tiles: HashMap<TileKey, (Tile, u64)>,
}

impl TileMap {
    /// An empty map with `policy`.
    pub fn new(policy: Policy) -> Self {
        Self {
            policy,
            lut: policy.lut(),
            tiles: HashMap::new(),
        }
    }

    /// The map's policy.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Applies any upload by the map's rule (a `fresh` map counts its voter); returns the
    /// tiles it updated.
    pub fn apply_update(&mut self, update: &Update, seq: u64) -> Vec<TileKey> {
        let initial = self.policy.params.initial;
        let mut changed = Vec::new();
        for key in update.tiles() {
            let new = !self.tiles.contains_key(&key);
            let entry = self
                .tiles
                .entry(key)
                .or_insert_with(|| (Tile::filled(initial), 0));
            if update.apply_to_tile(&mut entry.0, key, &self.lut) {
                entry.1 = seq;
                changed.push(key);
            } else if new {
                self.tiles.remove(&key);
            }
        }
        changed
    }

    /// Merges one upload (sequence number `seq`; on a `fresh` map, without a voter); returns
    /// the tiles it updated.
    pub fn apply_upload(&mut self, pose: &Pose2, masks: &PixelMasks, seq: u64) -> Vec<TileKey> {
        let initial = self.policy.params.initial;
        let mut changed = Vec::new();
        for key in footprint_tiles(pose) {
            let fresh = !self.tiles.contains_key(&key);
            let entry = self
                .tiles
                .entry(key)
                .or_insert_with(|| (Tile::filled(initial), 0));
            let reached = if self.lut.voted {
                crate::fresh::fresh_merge_window(&mut entry.0, key, pose, masks, Voter::NONE)
            } else {
                merge_into_tile(&mut entry.0, key, pose, masks, &self.lut) > 0
            };
            if reached {
                entry.1 = seq;
                changed.push(key);
            } else if fresh {
                self.tiles.remove(&key);
            }
        }
        changed
    }

    /// Applies a compact update (sequence number `seq`; on a `fresh` map, without a voter);
    /// returns the tiles it lists.
    pub fn apply_compact(&mut self, update: &crate::CompactUpdate, seq: u64) -> Vec<TileKey> {
        let initial = self.policy.params.initial;
        let keys = update.keys();
        for &key in &keys {
            let entry = self
                .tiles
                .entry(key)
                .or_insert_with(|| (Tile::filled(initial), 0));
            if self.lut.voted {
                crate::fresh::fresh_apply_update(&mut entry.0, key, update, Voter::NONE);
            } else {
                update.apply_to_tile(&mut entry.0, key);
            }
            entry.1 = seq;
        }
        keys
    }

    /// A copy of a tile, or a tile at the initial value when absent.
    pub fn tile_or_initial(&self, key: TileKey) -> Tile {
        self.tiles
            .get(&key)
            .map_or_else(|| Tile::filled(self.policy.params.initial), |t| t.0.clone())
    }

    /// Inserts or replaces a tile.
    pub fn insert(&mut self, key: TileKey, tile: Tile, version: u64) {
        self.tiles.insert(key, (tile, version));
    }

    /// The version of a tile (0 when absent).
    pub fn version(&self, key: TileKey) -> u64 {
        self.tiles.get(&key).map_or(0, |t| t.1)
    }

    /// Number of stored tiles.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// Whether no tile is stored.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// Iterates over `(key, tile, version)`.
    pub fn iter(&self) -> impl Iterator<Item = (TileKey, &Tile, u64)> {
        self.tiles.iter().map(|(k, (t, v))| (*k, t, *v))
    }

    /// Raw local values at `pose`.
    pub fn local_values(&self, pose: &Pose2) -> LocalValues {
        retrieve_local(self, pose, self.policy.params.initial)
    }

    /// A region of raw values, `[3, H, W]`.
    pub fn region(&self, i0: i64, j0: i64, width: u32, height: u32) -> Result<Vec<u8>, CoreError> {
        read_region(self, i0, j0, width, height, self.policy.params.initial)
    }

    /// Value of global pixel `(i, j)`, channel `k`.
    pub fn value(&self, k: usize, i: i64, j: i64) -> u8 {
        let key = crate::PixelIndex { i, j }.tile();
        self.tiles
            .get(&key)
            .map_or(self.policy.params.initial, |(t, _)| {
                t.get(k, (i - key.i0()) as usize, (j - key.j0()) as usize)
            })
    }
}

impl TileSource for TileMap {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.tiles.get(&key).map(|t| &t.0)
    }
}
