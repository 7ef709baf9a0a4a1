//! Merging a batch of committed uploads into the tiles: tiles in parallel, each tile's uploads in
//! commit order. Live ingestion and recovery replay share this one function.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use hrmap_core::{footprint_tiles, merge_into_tile, PixelMasks, Pose2, Tile, TileKey};

use crate::state::{MapState, TileVersion};

/// A committed upload to merge.
pub struct MergeItem {
    /// Its map.
    pub map: Arc<MapState>,
    /// Its pose.
    pub pose: Pose2,
    /// Its decoded raster.
    pub masks: PixelMasks,
    /// Its commit sequence number.
    pub seq: u64,
}

/// Merges `items` (sorted here into commit order) and publishes the new tile versions. An upload is skipped
/// for a tile whose version is already at or past its `seq` (it is in that tile already: this
/// makes replay after a checkpoint exact). Uses up to `workers` threads.
pub fn merge_batch(items: &mut [MergeItem], workers: usize) {
    if items.is_empty() {
        return;
    }
    items.sort_by_key(|item| item.seq);
    let items: &[MergeItem] = items;
    let mut groups: HashMap<(i64, TileKey), Vec<usize>> = HashMap::new();
    for (n, item) in items.iter().enumerate() {
        for key in footprint_tiles(&item.pose) {
            groups.entry((item.map.id, key)).or_default().push(n);
        }
    }
    let groups: Vec<((i64, TileKey), Vec<usize>)> = groups.into_iter().collect();
    let results: Mutex<Vec<(usize, TileKey, Arc<TileVersion>)>> = Mutex::new(Vec::new());
    let next = AtomicUsize::new(0);
    let work = || loop {
        let g = next.fetch_add(1, Ordering::Relaxed);
        let Some(((_, key), members)) = groups.get(g) else {
            break;
        };
        if let Some(version) = merge_tile(items, *key, members) {
            results
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push((members[0], *key, version));
        }
    };
    let workers = workers.clamp(1, groups.len());
    if workers == 1 {
        work();
    } else {
        std::thread::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(work);
            }
        });
    }
    publish(items, results.into_inner().unwrap_or_else(|e| e.into_inner()));
}

/// Applies the uploads `members` to tile `key`; `None` when none of them changed it.
fn merge_tile(items: &[MergeItem], key: TileKey, members: &[usize]) -> Option<Arc<TileVersion>> {
    let map = &items[members[0]].map;
    let current = map.tile(key);
    let mut version = current.as_ref().map_or(0, |c| c.version);
    let mut tile: Option<Tile> = None;
    for &n in members {
        let item = &items[n];
        if item.seq <= version {
            continue;
        }
        let t = tile.get_or_insert_with(|| match &current {
            Some(c) => c.tile.clone(),
            None => Tile::filled(map.policy.params.initial),
        });
        if merge_into_tile(t, key, &item.pose, &item.masks, &map.lut) > 0 {
            version = item.seq;
        }
    }
    let changed = version != current.as_ref().map_or(0, |c| c.version);
    changed.then(|| Arc::new(TileVersion::new(tile.expect("changed tile exists"), version)))
}

/// Publishes the new versions per map with the number of uploads each map took.
fn publish(items: &[MergeItem], versions: Vec<(usize, TileKey, Arc<TileVersion>)>) {
    let mut per_map: HashMap<i64, (Arc<MapState>, Vec<(TileKey, Arc<TileVersion>)>, u64, u64)> =
        HashMap::new();
    for item in items {
        let e = per_map
            .entry(item.map.id)
            .or_insert_with(|| (item.map.clone(), Vec::new(), 0, 0));
        e.2 += 1;
        e.3 = e.3.max(item.seq);
    }
    for (n, key, v) in versions {
        if let Some(e) = per_map.get_mut(&items[n].map.id) {
            e.1.push((key, v));
        }
    }
    for (_, (map, versions, uploads, last_seq)) in per_map {
        map.publish(versions, uploads, last_seq);
    }
}
