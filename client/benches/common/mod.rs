//! Helpers the client's benchmarks share.

use hrmap_client::cache::{CacheConfig, TileCache};
use hrmap_client::connection::TilesReply;
use hrmap_core::{Policy, Pose2, TileMap};

/// A tile cache holding map `"bench"` (with `policy`), warmed by refreshing at every pose
/// with replies served from `map`: only tiles the cache lacks or holds at an older version
/// travel, as from a server.
pub fn warm_cache(map: &TileMap, policy: Policy, poses: &[Pose2]) -> TileCache {
    let mut cache = TileCache::new(CacheConfig::default()).unwrap();
    cache.add_map("bench", policy);
    for pose in poses {
        let plan = cache.plan("bench", pose).unwrap();
        let mut reply = TilesReply::default();
        for (key, tile, version) in map.iter() {
            if plan.keys.contains(&key) && cache.version("bench", key) != version {
                reply.tiles.push((key, version, tile.encode_zstd(1).into()));
            }
        }
        cache.apply("bench", &plan, reply).unwrap();
    }
    cache
}
