//! The client's tile cache: tiles keyed by map and tile with their versions, bounded in bytes
//! with least-recently-used eviction, refreshed by pose with prefetch along the heading.
//!
//! A refresh is one `GetTiles` round trip for the tiles covering the window at the pose and
//! those covering the window `prefetch_ahead_m` further along the heading; it sends the
//! versions held and receives only tiles that changed. Tiles of the current refresh are never
//! evicted by it, so the bound holds as long as it is at least [`MIN_CACHE_BYTES`] (two windows
//! of at most 4 tiles each). Only decoded tile planes count towards the bound
//! ([`TILE_BYTES`] = 196,608 bytes a tile); bookkeeping adds well under 1%.

use std::collections::{BTreeMap, HashMap};

use hrmap_core::{covering_tiles, Policy, Pose2, Priors, Tile, TileKey, TileSource, TILE_BYTES};

use crate::connection::MapConnection;
use crate::error::{ClientError, Result};
use hrmap_proto::{TileSelector, TilesReply};

/// The smallest byte bound accepted: 8 tiles (the current window and the one ahead).
pub const MIN_CACHE_BYTES: usize = 8 * TILE_BYTES;

/// How the cache is bounded and how far it looks ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CacheConfig {
    /// Upper bound on the bytes of decoded tiles held (at least [`MIN_CACHE_BYTES`]).
    pub max_bytes: usize,
    /// Distance along the heading of the window whose tiles are prefetched, metres
    /// (0 disables prefetch).
    pub prefetch_ahead_m: f64,
}

impl Default for CacheConfig {
    /// 64 MiB (341 decoded tiles of 196,608 bytes, about 2.0 km² of map) and 40 m ahead (2-4 s
    /// of driving).
    fn default() -> Self {
        Self {
            max_bytes: 64 << 20,
            prefetch_ahead_m: 40.0,
        }
    }
}

/// Counters of a cache, for metrics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Refresh round trips made.
    pub refreshes: u64,
    /// Tiles received (new or changed).
    pub fetched_tiles: u64,
    /// Compressed bytes received.
    pub fetched_bytes: u64,
    /// Tiles evicted to keep the byte bound.
    pub evictions: u64,
    /// Tiles held now.
    pub tiles: u64,
    /// Bytes of decoded tiles held now.
    pub bytes: u64,
}

/// What one refresh did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefreshReport {
    /// Tiles asked about (current window and prefetch).
    pub asked: usize,
    /// Tiles that arrived because they were new or had changed.
    pub fetched: usize,
}

/// A request a refresh sends: the keys to ask about and the versions already held.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RefreshPlan {
    /// Tiles covering the window at the pose, then those ahead that are not among them.
    pub keys: Vec<TileKey>,
    /// `(key, version)` of the tiles among `keys` held now.
    pub have: Vec<(TileKey, u64)>,
}

struct Entry {
    tile: Tile,
    version: u64,
    /// Position in the LRU order (unique, increasing with every use).
    lru_seq: u64,
    /// The refresh that last used it (spared by that refresh's eviction).
    used_in: u64,
}

type MapId = u32;

/// Cached tiles of any number of maps.
pub struct TileCache {
    config: CacheConfig,
    maps: HashMap<String, (MapId, Policy)>,
    entries: HashMap<(MapId, TileKey), Entry>,
    /// `lru_seq` -> entry, least recently used first.
    lru: BTreeMap<u64, (MapId, TileKey)>,
    /// Refreshes applied.
    tick: u64,
    /// Next `lru_seq`.
    next_seq: u64,
    stats: CacheStats,
}

/// One map's tiles in a cache, as a [`TileSource`] for retrieval.
pub struct CachedMap<'a> {
    cache: &'a TileCache,
    id: MapId,
}

impl TileSource for CachedMap<'_> {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.cache.entries.get(&(self.id, key)).map(|e| &e.tile)
    }
}

impl TileCache {
    /// An empty cache; fails when the byte bound is below [`MIN_CACHE_BYTES`] or the
    /// lookahead is not a finite distance in `[0, 1000]` m.
    pub fn new(config: CacheConfig) -> Result<Self> {
        if config.max_bytes < MIN_CACHE_BYTES {
            return Err(ClientError::Config(format!(
                "tile cache bound {} bytes is below the minimum of {MIN_CACHE_BYTES} (8 tiles)",
                config.max_bytes
            )));
        }
        if !(config.prefetch_ahead_m.is_finite()
            && (0.0..=1000.0).contains(&config.prefetch_ahead_m))
        {
            return Err(ClientError::Config(format!(
                "prefetch distance must be in [0, 1000] m, got {}",
                config.prefetch_ahead_m
            )));
        }
        Ok(Self {
            config,
            maps: HashMap::new(),
            entries: HashMap::new(),
            lru: BTreeMap::new(),
            tick: 0,
            next_seq: 0,
            stats: CacheStats::default(),
        })
    }

    /// Registers a map with its policy (absent tiles read as its initial value). Registering
    /// again with another policy drops the map's tiles (they were merged under other rules).
    pub fn add_map(&mut self, name: &str, policy: Policy) {
        let next_id = self.maps.len() as MapId;
        match self.maps.get_mut(name) {
            Some((id, p)) if *p != policy => {
                *p = policy;
                let id = *id;
                self.drop_map_tiles(id);
            }
            Some(_) => {}
            None => {
                self.maps.insert(name.to_owned(), (next_id, policy));
            }
        }
    }

    fn drop_map_tiles(&mut self, id: MapId) {
        let keys: Vec<(MapId, TileKey)> =
            self.entries.keys().filter(|k| k.0 == id).copied().collect();
        for k in keys {
            self.remove(k);
        }
    }

    fn map_id(&self, map: &str) -> Result<(MapId, Policy)> {
        self.maps.get(map).copied().ok_or_else(|| {
            ClientError::Config(format!("map '{map}' is not registered with the tile cache"))
        })
    }

    /// The policy of a registered map.
    pub fn policy(&self, map: &str) -> Result<Policy> {
        Ok(self.map_id(map)?.1)
    }

    /// The configuration.
    pub fn config(&self) -> &CacheConfig {
        &self.config
    }

    /// Counters.
    pub fn stats(&self) -> CacheStats {
        CacheStats {
            tiles: self.entries.len() as u64,
            bytes: (self.entries.len() * TILE_BYTES) as u64,
            ..self.stats
        }
    }

    /// The version held of a tile (0 when none).
    pub fn version(&self, map: &str, key: TileKey) -> u64 {
        self.map_id(map)
            .ok()
            .and_then(|(id, _)| self.entries.get(&(id, key)))
            .map_or(0, |e| e.version)
    }

    /// Whether a tile is held.
    pub fn contains(&self, map: &str, key: TileKey) -> bool {
        self.map_id(map)
            .is_ok_and(|(id, _)| self.entries.contains_key(&(id, key)))
    }

    /// The tiles a refresh at `pose` asks about, with the versions held.
    pub fn plan(&self, map: &str, pose: &Pose2) -> Result<RefreshPlan> {
        let (id, _) = self.map_id(map)?;
        let mut keys = covering_tiles(pose);
        if self.config.prefetch_ahead_m > 0.0 {
            let (c, s) = pose.cos_sin();
            let d = self.config.prefetch_ahead_m;
            // The pose ahead is within 1 km of a valid pose: still finite and in range
            // except at the very edge of the supported area, where prefetch is skipped.
            if let Ok(ahead) = Pose2::new(pose.x_m + d * c, pose.y_m + d * s, pose.yaw_rad) {
                for k in covering_tiles(&ahead) {
                    if !keys.contains(&k) {
                        keys.push(k);
                    }
                }
            }
        }
        let have = keys
            .iter()
            .filter_map(|k| self.entries.get(&(id, *k)).map(|e| (*k, e.version)))
            .collect();
        Ok(RefreshPlan { keys, have })
    }

    /// Applies a reply to `plan`: new tiles replace old ones, a tile reported at version 0 is
    /// dropped (it reads as the initial value), every planned tile counts as just used, then
    /// least-recently-used tiles of earlier refreshes are evicted down to the bound. A reply
    /// that does not decode changes nothing.
    pub fn apply(
        &mut self,
        map: &str,
        plan: &RefreshPlan,
        reply: TilesReply,
    ) -> Result<RefreshReport> {
        let (id, _) = self.map_id(map)?;
        let mut decoded = Vec::with_capacity(reply.tiles.len());
        let mut fetched_bytes = 0u64;
        for (key, version, data) in reply.tiles {
            if !plan.keys.contains(&key) {
                return Err(ClientError::Protocol(format!(
                    "the server sent tile {key}, which was not asked for"
                )));
            }
            fetched_bytes += data.len() as u64;
            decoded.push((key, version, Tile::decode_zstd(&data)?));
        }
        self.tick += 1;
        let now = self.tick;
        let fetched = decoded.len();
        for (key, version, tile) in decoded {
            self.remove((id, key));
            let lru_seq = self.next_seq;
            self.next_seq += 1;
            self.entries.insert(
                (id, key),
                Entry {
                    tile,
                    version,
                    lru_seq,
                    used_in: now,
                },
            );
            self.lru.insert(lru_seq, (id, key));
        }
        for (key, version) in reply.versions {
            if version == 0 {
                self.remove((id, key));
            }
        }
        for key in &plan.keys {
            self.touch((id, *key), now);
        }
        self.evict(now);
        self.stats.refreshes += 1;
        self.stats.fetched_tiles += fetched as u64;
        self.stats.fetched_bytes += fetched_bytes;
        Ok(RefreshReport {
            asked: plan.keys.len(),
            fetched,
        })
    }

    /// Brings the tiles covering the window at `pose` (and ahead of it) up to date: one round
    /// trip; only changed tiles travel.
    pub async fn refresh(
        &mut self,
        conn: &mut MapConnection,
        map: &str,
        pose: &Pose2,
    ) -> Result<RefreshReport> {
        let plan = self.plan(map, pose)?;
        let reply = conn
            .get_tiles(map, &TileSelector::Keys(plan.keys.clone()), &plan.have)
            .await?;
        self.apply(map, &plan, reply)
    }

    /// One map's tiles as a [`TileSource`].
    pub fn view(&self, map: &str) -> Result<CachedMap<'_>> {
        Ok(CachedMap {
            cache: self,
            id: self.map_id(map)?.0,
        })
    }

    /// Computes the priors at `pose` from the cached tiles into `out` (no network).
    pub fn priors_into(&self, map: &str, pose: &Pose2, out: &mut Priors) -> Result<()> {
        let (id, policy) = self.map_id(map)?;
        out.compute(&CachedMap { cache: self, id }, pose, &policy.params);
        Ok(())
    }

    /// Raw local values at `pose` from the cached tiles.
    pub fn local_values(&self, map: &str, pose: &Pose2) -> Result<hrmap_core::LocalValues> {
        let (id, policy) = self.map_id(map)?;
        Ok(hrmap_core::retrieve_local(
            &CachedMap { cache: self, id },
            pose,
            policy.params.initial,
        ))
    }

    fn touch(&mut self, key: (MapId, TileKey), now: u64) {
        let Some(e) = self.entries.get_mut(&key) else {
            return;
        };
        self.lru.remove(&e.lru_seq);
        e.lru_seq = self.next_seq;
        e.used_in = now;
        self.next_seq += 1;
        self.lru.insert(e.lru_seq, key);
    }

    fn remove(&mut self, key: (MapId, TileKey)) {
        if let Some(e) = self.entries.remove(&key) {
            self.lru.remove(&e.lru_seq);
        }
    }

    /// Evicts the least recently used tiles until the bound holds, sparing those used by
    /// refresh `now` (they are the most recent, so reaching one means only they are left).
    fn evict(&mut self, now: u64) {
        while self.entries.len() * TILE_BYTES > self.config.max_bytes {
            let Some((_, &key)) = self.lru.iter().next() else {
                break;
            };
            if self.entries.get(&key).is_some_and(|e| e.used_in == now) {
                break;
            }
            self.remove(key);
            self.stats.evictions += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::TILE_PLANE;

    fn tile_bytes(v: u8) -> Vec<u8> {
        let mut t = Tile::filled(0);
        t.as_mut_bytes()[..TILE_PLANE].fill(v);
        t.encode_zstd(1)
    }

    /// The reply a server holding `server` (key -> (version, value)) gives to `plan`.
    fn reply(plan: &RefreshPlan, server: &HashMap<TileKey, (u64, u8)>) -> TilesReply {
        let mut r = TilesReply::default();
        for k in &plan.keys {
            let (version, v) = server.get(k).copied().unwrap_or((0, 0));
            let held = plan.have.iter().find(|h| h.0 == *k).map_or(0, |h| h.1);
            if version != 0 && version != held {
                r.tiles.push((*k, version, tile_bytes(v).into()));
            }
            r.versions.push((*k, version));
        }
        r
    }

    fn cache(max_tiles: usize, ahead: f64) -> TileCache {
        let mut c = TileCache::new(CacheConfig {
            max_bytes: max_tiles * TILE_BYTES,
            prefetch_ahead_m: ahead,
        })
        .unwrap();
        c.add_map("m", Policy::paper());
        c
    }

    #[test]
    fn a_changed_tile_is_refetched_and_an_unchanged_one_is_not() {
        let mut c = cache(16, 0.0);
        // A pose whose window straddles tiles (0,0) and (1,0): x = 76.8 m is the boundary.
        let pose = Pose2::new(76.8, 30.0, 0.0).unwrap();
        let plan = c.plan("m", &pose).unwrap();
        assert_eq!(plan.keys, vec![TileKey::new(0, 0), TileKey::new(1, 0)]);
        let mut server =
            HashMap::from([(TileKey::new(0, 0), (5, 30)), (TileKey::new(1, 0), (7, 60))]);
        let rep = c.apply("m", &plan, reply(&plan, &server)).unwrap();
        assert_eq!(rep.fetched, 2);
        let values = c.local_values("m", &pose).unwrap();
        assert_eq!(values.get(0, 0, 50), 60); // front: tile (1, 0)
        assert_eq!(values.get(0, 199, 50), 30); // back: tile (0, 0)

        // Nothing changed: nothing travels.
        let plan = c.plan("m", &pose).unwrap();
        assert_eq!(
            plan.have,
            vec![(TileKey::new(0, 0), 5), (TileKey::new(1, 0), 7)]
        );
        assert_eq!(
            c.apply("m", &plan, reply(&plan, &server)).unwrap().fetched,
            0
        );

        // Tile (1, 0) changes: only it travels, and the prior shows the new value.
        server.insert(TileKey::new(1, 0), (9, 90));
        let plan = c.plan("m", &pose).unwrap();
        let r = reply(&plan, &server);
        assert_eq!(r.tiles.len(), 1);
        assert_eq!(c.apply("m", &plan, r).unwrap().fetched, 1);
        assert_eq!(c.version("m", TileKey::new(1, 0)), 9);
        assert_eq!(c.version("m", TileKey::new(0, 0)), 5);
        assert_eq!(c.local_values("m", &pose).unwrap().get(0, 0, 50), 90);
        assert_eq!(c.stats().fetched_tiles, 3);
    }

    #[test]
    fn the_byte_bound_holds_with_lru_eviction() {
        let mut c = cache(8, 40.0);
        let mut server = HashMap::new();
        // Drive east along y = 30 for 2 km: every tile seen exists on the server.
        for step in 0..200 {
            let pose = Pose2::new(step as f64 * 10.0, 30.0, 0.0).unwrap();
            let plan = c.plan("m", &pose).unwrap();
            for k in &plan.keys {
                server.entry(*k).or_insert((1, 40));
            }
            c.apply("m", &plan, reply(&plan, &server)).unwrap();
            let s = c.stats();
            assert!(
                s.bytes as usize <= 8 * TILE_BYTES,
                "step {step}: {} bytes",
                s.bytes
            );
            // The current window is always held.
            for k in covering_tiles(&pose) {
                assert!(c.contains("m", k), "step {step}: {k} evicted");
            }
        }
        let s = c.stats();
        assert!(s.evictions > 0);
        // The tiles behind the vehicle went first: the start of the drive is gone.
        assert!(!c.contains("m", TileKey::new(0, 0)));
    }

    #[test]
    fn prefetch_fetches_the_window_ahead_along_the_heading() {
        let c = cache(16, 80.0);
        // Heading north (yaw = pi/2) from the middle of tile (0, 0): 80 m ahead is tile (0, 1).
        let pose = Pose2::new(38.4, 38.4, std::f64::consts::FRAC_PI_2).unwrap();
        let plan = c.plan("m", &pose).unwrap();
        assert!(plan.keys.contains(&TileKey::new(0, 1)));
        assert!(!covering_tiles(&pose).contains(&TileKey::new(0, 1)));
    }

    #[test]
    fn bad_configuration_and_replies_are_refused() {
        assert!(TileCache::new(CacheConfig {
            max_bytes: MIN_CACHE_BYTES - 1,
            prefetch_ahead_m: 0.0
        })
        .is_err());
        assert!(TileCache::new(CacheConfig {
            max_bytes: MIN_CACHE_BYTES,
            prefetch_ahead_m: f64::NAN
        })
        .is_err());
        let mut c = cache(8, 0.0);
        let pose = Pose2::new(10.0, 10.0, 0.0).unwrap();
        let plan = c.plan("m", &pose).unwrap();
        let mut r = TilesReply::default();
        r.tiles
            .push((TileKey::new(50, 50), 1, tile_bytes(1).into()));
        assert!(matches!(
            c.apply("m", &plan, r),
            Err(ClientError::Protocol(_))
        ));
        let mut r = TilesReply::default();
        r.tiles.push((plan.keys[0], 1, vec![1, 2, 3].into()));
        assert!(c.apply("m", &plan, r).is_err());
        assert_eq!(c.stats().tiles, 0, "a bad reply changes nothing");
        assert!(c.plan("other", &pose).is_err());
    }
}
