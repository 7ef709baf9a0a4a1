//! What a server knows about its maps, the same way for the gRPC API, the viewer and map
//! export, on a single server and on a cluster node: a map by name, its info, the list,
//! every tile's current version, and the cells of tiles.

use std::collections::BTreeMap;
use std::sync::Arc;

use hrmap_core::{footprint_tiles, TileKey};
use hrmap_proto::MapInfo;

use crate::error::Result;
use crate::state::{MapState, Registry};
use crate::store::{Store, LEASE_BUCKETS};

/// The map `name` (on a cluster node, also one another node created).
pub async fn find(
    store: &Store,
    registry: &Registry,
    cluster: bool,
    name: &str,
) -> Result<Arc<MapState>> {
    if cluster {
        crate::cluster::maps::get(store, registry, name).await
    } else {
        registry.get(name)
    }
}

/// The cells of tiles `keys` of `map`, as reads see them: on a single server its resident
/// tiles (loading the evicted ones), on a cluster node the stored planes with the log's
/// uploads since.
pub async fn read_cells(
    store: &Store,
    map: &Arc<MapState>,
    keys: &[TileKey],
    cluster: bool,
) -> Result<Vec<(TileKey, Arc<crate::state::TileCell>)>> {
    if cluster {
        crate::cluster::reads::read_cells(store, map, keys).await
    } else {
        crate::residency::read_cells(store, map, keys).await
    }
}

/// A map's info. On a single server from memory; on a cluster node its counters come from
/// the log and its tiles are the stored ones (as of the last checkpoint of each bucket).
pub async fn info(store: &Store, map: &MapState, cluster: bool) -> Result<MapInfo> {
    if !cluster {
        return Ok(MapInfo {
            name: map.name.clone(),
            policy: map.policy,
            uploads: map.uploads(),
            tiles: map.tile_count() as u64,
            last_seq: map.last_seq(),
            quarantined: None,
        });
    }
    let counts = store.map_counts(map.id).await?;
    Ok(MapInfo {
        name: map.name.clone(),
        policy: map.policy,
        uploads: counts.uploads,
        tiles: store.tile_keys(map.id).await?.len() as u64,
        last_seq: counts.last_seq,
        quarantined: None,
    })
}

/// Every map `visible` lets through, then the quarantined ones, by name.
pub async fn list(
    store: &Store,
    registry: &Registry,
    cluster: bool,
    visible: impl Fn(&str) -> bool,
) -> Result<Vec<MapInfo>> {
    if cluster {
        crate::cluster::maps::refresh(store, registry).await?;
    }
    let mut maps = Vec::new();
    for m in registry.all().into_iter().filter(|m| visible(&m.name)) {
        maps.push(info(store, &m, cluster).await?);
    }
    maps.extend(
        registry
            .quarantined()
            .into_iter()
            .filter(|(name, _)| visible(name))
            .map(|(name, reason)| MapInfo::quarantined(name, reason)),
    );
    Ok(maps)
}

/// The tiles `(tx, ty)` with `min.tx <= tx <= max.tx` and `min.ty <= ty <= max.ty`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileBounds {
    /// Lower corner (inclusive).
    pub min: TileKey,
    /// Upper corner (inclusive).
    pub max: TileKey,
}

impl TileBounds {
    /// Every tile.
    pub const ALL: Self = Self {
        min: TileKey {
            tx: i32::MIN,
            ty: i32::MIN,
        },
        max: TileKey {
            tx: i32::MAX,
            ty: i32::MAX,
        },
    };

    /// Whether `key` is inside.
    pub fn contains(&self, key: TileKey) -> bool {
        (self.min.tx..=self.max.tx).contains(&key.tx)
            && (self.min.ty..=self.max.ty).contains(&key.ty)
    }
}

/// Every tile of the map within `bounds` that holds a written value, with its current version
/// (the sequence number of the last upload merged into it).
///
/// On a single server: the stored tiles, overridden by the tiles in memory (which are at
/// least as new). On a cluster node: the stored tiles, raised by the uploads of the log after
/// the oldest bucket watermark whose footprint covers them (an over-approximation: an
/// upload's footprint may include a tile it leaves unchanged, as the merge does on a single
/// server).
pub async fn tile_versions(
    store: &Store,
    map: &MapState,
    cluster: bool,
    bounds: TileBounds,
) -> Result<BTreeMap<TileKey, u64>> {
    let mut versions: BTreeMap<TileKey, u64> = store
        .tile_versions(map.id, bounds.min, bounds.max)
        .await?
        .into_iter()
        .collect();
    if cluster {
        let buckets = store.buckets().await?;
        let oldest = if buckets.len() < LEASE_BUCKETS {
            0
        } else {
            buckets.iter().map(|b| b.checkpoint_seq).min().unwrap_or(0)
        };
        let from = oldest.max(map.checkpoint_seq());
        // A window's tiles follow from its pose, a compact upload's are in its payload.
        let compact: BTreeMap<u64, Vec<TileKey>> = store
            .compact_tiles_after(map.id, from)
            .await?
            .into_iter()
            .collect();
        for upload in store.upload_poses_after(map.id, from).await? {
            let keys = match compact.get(&upload.seq) {
                Some(keys) => keys.clone(),
                None => footprint_tiles(&upload.pose),
            };
            for key in keys.into_iter().filter(|k| bounds.contains(*k)) {
                let v = versions.entry(key).or_insert(0);
                *v = (*v).max(upload.seq);
            }
        }
    } else {
        for (key, cell) in map.resident() {
            let version = cell.version();
            if version > 0 && bounds.contains(key) {
                versions.insert(key, version);
            }
        }
    }
    Ok(versions)
}
