//! `hrmap prior`: both HRMapNet priors at each pose, through one tile cache: the local map
//! `[Q, 3, 200, 100]` (0/1), the 0.6 m query map `[Q, 3, 100, 50]` (0/1) and the query cells
//! `[Q, 5000]` (indices `r * 50 + c`, -1 where padded).

use hrmap_core::{Pose2, Priors, QUERY_CELLS};

use crate::error::Result;
use hrmap_client::cache::{CacheConfig, TileCache};
use hrmap_client::MapConnection;

/// The priors of every pose, concatenated in pose order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PriorArrays {
    /// `[Q, 3, 200, 100]` of 0/1.
    pub local: Vec<u8>,
    /// `[Q, 3, 100, 50]` of 0/1.
    pub query_map: Vec<u8>,
    /// `[Q, 5000]`, -1 where padded.
    pub query_cells: Vec<i64>,
}

/// Fetches tiles for each pose (only changed tiles travel) and computes its priors.
pub async fn priors(conn: &mut MapConnection, map: &str, poses: &[Pose2]) -> Result<PriorArrays> {
    let info = conn.get_map(map).await?;
    let mut cache = TileCache::new(CacheConfig::default())?;
    cache.add_map(map, info.policy);
    let mut priors = Priors::new(QUERY_CELLS)?;
    let mut out = PriorArrays::default();
    for pose in poses {
        cache.refresh(conn, map, pose).await?;
        cache.priors_into(map, pose, &mut priors)?;
        out.local.extend_from_slice(priors.local.as_slice());
        out.query_map.extend_from_slice(priors.query.map());
        out.query_cells.extend_from_slice(priors.query.cells());
    }
    Ok(out)
}
