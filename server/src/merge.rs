//! Merging a batch of committed uploads into the tiles: tiles in parallel, each tile's uploads in
//! commit order. Live ingestion and recovery replay share this one function.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use hrmap_core::{MergeLut, Tile, TileKey, Update};

use crate::state::{MapState, TileData};

/// Tile applications (an upload merged into one tile) per merge thread: a batch with fewer
/// merges on the calling thread alone. Starting a scoped thread costs tens of microseconds
/// of CPU (its stack mapped, its wake-up and join), about what a few applications cost.
pub const APPLICATIONS_PER_WORKER: usize = 32;

/// A committed upload to merge.
pub struct MergeItem {
    /// Its map.
    pub map: Arc<MapState>,
    /// Its decoded content.
    pub update: Update,
    /// Its commit sequence number.
    pub seq: u64,
}

/// Merges `items` (sorted here into commit order) into their tiles, in place. An upload is skipped
/// for a tile whose version is already at or past its `seq` (it is in that tile already: this
/// makes replay after a checkpoint exact). Uses up to `workers` threads, one per
/// [`APPLICATIONS_PER_WORKER`] tile applications of the batch: a thread costs more to start
/// than a small batch (one compact update, a few every-frame uploads) costs to merge.
pub fn merge_batch(items: &mut [MergeItem], workers: usize) {
    merge_batch_where(items, workers, &|_, _| true);
    count(items);
}

/// [`merge_batch`] into the tiles `keep(map_id, key)` accepts only (a cluster node's buckets),
/// without counting uploads per map (a cluster counts them in the log).
pub fn merge_batch_where(
    items: &mut [MergeItem],
    workers: usize,
    keep: &(dyn Fn(i64, TileKey) -> bool + Sync),
) {
    if items.is_empty() {
        return;
    }
    items.sort_by_key(|item| item.seq);
    let items: &[MergeItem] = items;
    let mut groups: HashMap<(i64, TileKey), Vec<usize>> = HashMap::new();
    for (n, item) in items.iter().enumerate() {
        for key in item.update.tiles() {
            if keep(item.map.id, key) {
                groups.entry((item.map.id, key)).or_default().push(n);
            }
        }
    }
    if groups.is_empty() {
        return;
    }
    let groups: Vec<((i64, TileKey), Vec<usize>)> = groups.into_iter().collect();
    let next = AtomicUsize::new(0);
    let work = || loop {
        let g = next.fetch_add(1, Ordering::Relaxed);
        let Some(((_, key), members)) = groups.get(g) else {
            break;
        };
        merge_tile(items, *key, members);
    };
    let applications: usize = groups.iter().map(|(_, members)| members.len()).sum();
    let workers = workers
        .min(groups.len())
        .min(applications / APPLICATIONS_PER_WORKER)
        .max(1);
    if workers == 1 {
        work();
    } else {
        // The calling thread is one of the workers.
        std::thread::scope(|scope| {
            for _ in 1..workers {
                scope.spawn(work);
            }
            work();
        });
    }
}

/// Applies the uploads `members` (in commit order) to tile `key`, in place.
fn merge_tile(items: &[MergeItem], key: TileKey, members: &[usize]) {
    let map = &items[members[0]].map;
    let cell = map.tile_or_insert(key);
    let mut data = cell.write();
    let before = data.version;
    let TileData { tile, version } = &mut *data;
    apply_in_order(
        tile,
        version,
        key,
        &map.lut,
        members.iter().map(|&n| {
            let item = &items[n];
            (item.seq, &item.update)
        }),
    );
    let (untouched, changed) = (data.version == 0, data.version != before);
    drop(data);
    if untouched {
        map.remove_if_untouched(key);
    } else if changed {
        map.mark_dirty(key);
    }
}

/// The replay rule, for every path that applies uploads to a tile (the merger, and a cluster
/// read applying the log's suffix): uploads in commit order, each skipped when the tile's
/// version is already at or past its seq; one that touches the tile makes its seq the version.
pub fn apply_in_order<'a>(
    tile: &mut Tile,
    version: &mut u64,
    key: TileKey,
    lut: &MergeLut,
    uploads: impl IntoIterator<Item = (u64, &'a Update)>,
) {
    for (seq, update) in uploads {
        if seq > *version && update.apply_to_tile(tile, key, lut) {
            *version = seq;
        }
    }
}

/// Counts the uploads each map took.
fn count(items: &[MergeItem]) {
    let mut per_map: HashMap<i64, (&Arc<MapState>, u64, u64)> = HashMap::new();
    for item in items {
        let e = per_map.entry(item.map.id).or_insert((&item.map, 0, 0));
        e.1 += 1;
        e.2 = e.2.max(item.seq);
    }
    for (map, uploads, last_seq) in per_map.into_values() {
        map.count_uploads(uploads, last_seq);
    }
}
