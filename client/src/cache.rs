//! A client-side tile cache keyed by tile with versions: a refresh sends the versions held and
//! receives only tiles that changed.

use std::collections::HashMap;

use hrmap_core::{retrieve_local, LocalValues, Policy, Pose2, Tile, TileKey, TileSource};

use crate::connection::{MapConnection, TileSelector, TilesReply};
use crate::error::Result;

/// Cached tiles of one map.
pub struct TileCache {
    map: String,
    policy: Policy,
    tiles: HashMap<TileKey, (Tile, u64)>,
    fetched_tiles: u64,
}

impl TileCache {
    /// An empty cache for `map` with its policy (absent tiles read as its initial value).
    pub fn new(map: impl Into<String>, policy: Policy) -> Self {
        Self {
            map: map.into(),
            policy,
            tiles: HashMap::new(),
            fetched_tiles: 0,
        }
    }

    /// The map's policy.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Tiles received from the server so far (a measure of refresh traffic).
    pub fn fetched_tiles(&self) -> u64 {
        self.fetched_tiles
    }

    /// The version held of a tile (0 when none).
    pub fn version(&self, key: TileKey) -> u64 {
        self.tiles.get(&key).map_or(0, |t| t.1)
    }

    /// Applies a reply: new tiles replace old ones; a tile the server reports at version 0 is
    /// dropped (it reads as the initial value).
    pub fn apply(&mut self, reply: TilesReply) -> Result<()> {
        for (key, version, data) in reply.tiles {
            let tile = Tile::decode_zstd(&data)?;
            self.tiles.insert(key, (tile, version));
            self.fetched_tiles += 1;
        }
        for (key, version) in reply.versions {
            if version == 0 {
                self.tiles.remove(&key);
            }
        }
        Ok(())
    }

    /// Brings the tiles covering the window at `pose` up to date.
    pub async fn refresh(&mut self, conn: &mut MapConnection, pose: &Pose2) -> Result<()> {
        let have: Vec<(TileKey, u64)> = hrmap_core::covering_tiles(pose)
            .into_iter()
            .filter_map(|k| self.tiles.get(&k).map(|t| (k, t.1)))
            .collect();
        let reply = conn
            .get_tiles(&self.map, &TileSelector::Pose(*pose), &have)
            .await?;
        self.apply(reply)
    }

    /// Raw local values at `pose` from the cached tiles.
    pub fn local_values(&self, pose: &Pose2) -> LocalValues {
        retrieve_local(self, pose, self.policy.params.initial)
    }
}

impl TileSource for TileCache {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.tiles.get(&key).map(|t| &t.0)
    }
}
