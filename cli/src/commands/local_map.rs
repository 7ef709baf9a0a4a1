//! `hrmap local-map`: the local prior at each pose, `[Q, 3, 200, 100]`, thresholded
//! (`v > S_th`) or raw.

use hrmap_core::{Pose2, LOCAL_LEN};

use crate::error::Result;
use hrmap_client::cache::{CacheConfig, TileCache};
use hrmap_client::MapConnection;

/// The local prior at every pose, concatenated; tiles are fetched through one cache, so a tile
/// shared by consecutive poses travels once.
pub async fn local_map(
    conn: &mut MapConnection,
    map: &str,
    poses: &[Pose2],
    raw: bool,
) -> Result<Vec<u8>> {
    let info = conn.get_map(map).await?;
    let s_th = info.policy.params.s_th;
    let mut cache = TileCache::new(CacheConfig::default())?;
    cache.add_map(map, info.policy);
    let mut out = Vec::with_capacity(poses.len() * LOCAL_LEN);
    for pose in poses {
        cache.refresh(conn, map, pose).await?;
        let values = cache.local_values(map, pose)?;
        if raw {
            out.extend_from_slice(values.as_slice());
        } else {
            out.extend_from_slice(values.threshold(s_th).as_slice());
        }
    }
    Ok(out)
}
