//! The applier of a cluster node, one task: it keeps the buckets it merges in step with the
//! leases the lease task holds, tails the log for the rows of those buckets, and checkpoints
//! their tiles under a fence.
//!
//! - Taking a bucket (a new lease or a new epoch): the stored tiles of the bucket are marked as
//!   in the store (loaded when a merge needs them), the log from the bucket's checkpoint up to
//!   the cursor is replayed into them, then the bucket is marked ready in its lease row.
//! - The tail: the log's head first, then the rows after the cursor up to it that touch a
//!   bucket held; commits are serialized, so every row up to the head is visible. After the
//!   merge the cursor moves to the head and is published (`cluster_nodes.applied_seq`).
//! - Giving a bucket up (released, expired, fenced): its tiles are forgotten, changed or not.
//! - Checkpoints: the changed tiles of the buckets held and each bucket's watermark, in one
//!   transaction that first checks (and locks) each lease; a bucket whose lease is gone writes
//!   nothing and is given up.
//!
//! Per tile the uploads apply in sequence order, and an upload at or below a tile's version is
//! skipped, so replaying from any watermark at or below the true one is exact.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::TileKey;
use hrmap_proto::Bytes;
use tokio::sync::watch;

use super::leases::Held;
use super::partition::{bucket_of, mask_of};
use super::ClusterConfig;
use crate::error::{Result, ServerError};
use crate::merge::{merge_batch_where, MergeItem};
use crate::metrics::Metrics;
use crate::residency::{self, Bound, Dirty};
use crate::state::{MapState, Registry, TileCell};
use crate::store::{Lease, LogRow, Store};

/// Log rows per tail query.
const TAIL_LIMIT: usize = 1024;

/// Wait after a failed round before the next.
const ERROR_BACKOFF: Duration = Duration::from_millis(200);

/// What the applier needs.
pub struct Applier {
    /// Database.
    pub store: Store,
    /// Maps.
    pub registry: Arc<Registry>,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// The node.
    pub config: ClusterConfig,
    /// Threads merging one batch.
    pub workers: usize,
    /// Time between checkpoints.
    pub checkpoint_interval: Duration,
    /// The cursor, shared for `GET /cluster`.
    pub cursor: Arc<AtomicU64>,
    /// Shared with the lease task.
    pub lease_rows: super::leases::LeaseRows,
    /// The node's acknowledgements: told what this applier applied, and waking it after each
    /// local commit.
    pub acks: Arc<super::acks::Acks>,
    /// Most tiles in memory (`--tile-memory-mb`).
    pub max_tiles: usize,
}

struct State {
    cursor: u64,
    published: u64,
    owned: BTreeMap<u32, Lease>,
    maps: HashMap<i64, Arc<MapState>>,
    checkpointed_at: u64,
    /// The checkpoint being written, if any (one at a time).
    writing: Option<tokio::task::JoinHandle<Result<Checkpointed>>>,
}

/// A checkpoint collected by the applier, written by a task of its own.
struct CheckpointJob {
    store: Store,
    node_id: String,
    lease_rows: super::leases::LeaseRows,
    leases: Vec<Lease>,
    cells: Vec<(u32, i64, TileKey, Arc<TileCell>)>,
    taken: Vec<(Arc<MapState>, Vec<TileKey>)>,
    seq: u64,
}

/// A checkpoint written: the buckets fenced off, the tiles stored, its watermark.
struct Checkpointed {
    fenced: Vec<u32>,
    written: usize,
    seq: u64,
}

impl CheckpointJob {
    /// Compresses the tiles at their current versions (at or past `seq`: a tile that holds
    /// more than the watermark is still exact, since reads and replays skip what it holds),
    /// then writes them and the watermarks under the fence. On failure the tiles go back to
    /// their maps' work lists.
    async fn write(self) -> Result<Checkpointed> {
        let CheckpointJob {
            store,
            node_id,
            lease_rows,
            leases,
            cells,
            taken,
            seq,
        } = self;
        let encoded = tokio::task::spawn_blocking(move || {
            cells
                .into_iter()
                .map(|(b, map_id, key, cell)| {
                    let (version, zstd) = cell.zstd();
                    (b, map_id, key, version, zstd, cell)
                })
                .collect::<Vec<_>>()
        })
        .await
        .map_err(|e| ServerError::Serve(format!("tile encoding failed: {e}")));
        let encoded = match encoded {
            Ok(e) => e,
            Err(e) => {
                for (map, keys) in taken {
                    map.restore_dirty(keys);
                }
                return Err(e);
            }
        };
        let mut tiles: HashMap<u32, Vec<(i64, TileKey, u64, Bytes)>> = HashMap::new();
        for (b, map_id, key, version, zstd, _) in &encoded {
            tiles
                .entry(*b)
                .or_default()
                .push((*map_id, *key, *version, zstd.clone()));
        }
        let result = store
            .checkpoint_buckets(&node_id, &leases, &tiles, seq, &lease_rows)
            .await;
        match result {
            Ok(fenced) => {
                for (b, _, _, version, _, cell) in &encoded {
                    if !fenced.contains(b) {
                        cell.mark_persisted(*version);
                    }
                }
                let written = tiles
                    .iter()
                    .filter(|(b, _)| !fenced.contains(b))
                    .map(|(_, t)| t.len())
                    .sum();
                Ok(Checkpointed {
                    fenced,
                    written,
                    seq,
                })
            }
            Err(e) => {
                for (map, keys) in taken {
                    map.restore_dirty(keys);
                }
                Err(e)
            }
        }
    }
}

impl Applier {
    /// Runs until `stop` flips; then writes a final checkpoint and frees the node's leases,
    /// so that the other nodes take its buckets at once.
    pub async fn run(self, mut held: watch::Receiver<Held>, mut stop: watch::Receiver<bool>) {
        let cursor = loop {
            match self.store.max_seq().await {
                Ok(c) => break c,
                Err(e) => {
                    tracing::warn!(error = %e, "cluster applier: reading the log's head");
                    tokio::time::sleep(ERROR_BACKOFF).await;
                }
            }
        };
        let mut st = State {
            cursor,
            published: 0,
            owned: BTreeMap::new(),
            maps: HashMap::new(),
            checkpointed_at: cursor,
            writing: None,
        };
        self.cursor.store(cursor, Ordering::Release);
        let mut last_checkpoint = Instant::now();
        loop {
            if *stop.borrow() {
                break;
            }
            let holding = held.borrow_and_update().clone();
            let mut busy = false;
            let step = async {
                self.reconcile(&mut st, &holding).await?;
                busy = self.tail(&mut st).await?;
                if st.writing.as_ref().is_some_and(|w| w.is_finished()) {
                    let done = st.writing.take().expect("a checkpoint in flight").await;
                    self.checkpoint_done(&mut st, done);
                }
                if st.writing.is_none() && last_checkpoint.elapsed() >= self.checkpoint_interval {
                    last_checkpoint = Instant::now();
                    // Written beside the tail: merging goes on while tiles are compressed and
                    // stored.
                    st.writing = self
                        .checkpoint_job(&mut st)
                        .map(|job| tokio::spawn(job.write()));
                }
                Ok::<_, ServerError>(())
            };
            let pause = match step.await {
                Ok(()) if busy => Duration::ZERO,
                Ok(()) => self.config.poll,
                Err(e) => {
                    tracing::warn!(error = %e, "cluster applier round failed; retrying");
                    ERROR_BACKOFF
                }
            };
            if !pause.is_zero() {
                tokio::select! {
                    _ = tokio::time::sleep(pause) => {}
                    _ = self.acks.committed.notified() => {}
                    _ = held.changed() => {}
                    _ = crate::listener::stopped(&mut stop) => {}
                }
            }
        }
        if let Err(e) = self.tail(&mut st).await {
            tracing::warn!(error = %e, "cluster applier: last tail failed");
        }
        if self.checkpoint_now(&mut st).await {
            tracing::info!("final cluster checkpoint written");
        }
        let _rows = self.lease_rows.lock().await;
        if let Err(e) = self.store.reset_node(&self.config.node_id).await {
            tracing::warn!(error = %e, "freeing the node's leases failed; they expire");
        }
    }

    /// Gives up the buckets no longer held (or held under another epoch) and takes the new
    /// ones.
    async fn reconcile(&self, st: &mut State, held: &Held) -> Result<()> {
        let want: BTreeMap<u32, Lease> = if held.until > Instant::now() {
            held.leases.iter().map(|l| (l.bucket, *l)).collect()
        } else {
            if !st.owned.is_empty() {
                tracing::warn!(
                    buckets = st.owned.len(),
                    "the leases lapsed before a lease round renewed them; giving the buckets up"
                );
            }
            BTreeMap::new()
        };
        let gone: Vec<u32> = st
            .owned
            .iter()
            .filter(|(b, l)| want.get(b) != Some(l))
            .map(|(b, _)| *b)
            .collect();
        self.give_up(st, &gone);
        let new: Vec<Lease> = want
            .values()
            .filter(|l| !st.owned.contains_key(&l.bucket))
            .copied()
            .collect();
        if !new.is_empty() {
            self.take(st, &new).await?;
        }
        Ok(())
    }

    /// Forgets every tile of `buckets`, in memory, in the store only, or changed.
    fn forget(&self, buckets: &HashSet<u32>) {
        for map in self.registry.all() {
            map.drop_tiles_where(|k| buckets.contains(&bucket_of(map.id, k)));
        }
    }

    /// Gives up `buckets`: forgets their tiles and stops merging them.
    fn give_up(&self, st: &mut State, buckets: &[u32]) {
        if buckets.is_empty() {
            return;
        }
        self.forget(&buckets.iter().copied().collect());
        for b in buckets {
            st.owned.remove(b);
        }
        self.acks.local_applied(st.owned.keys().copied(), st.cursor);
        self.metrics
            .cluster
            .buckets_dropped
            .inc_by(buckets.len() as u64);
        self.metrics.cluster.buckets_held.set(st.owned.len() as i64);
        tracing::info!(buckets = ?buckets, "buckets given up");
    }

    /// Takes `new` leases: their stored tiles, then the log from their checkpoint to the
    /// cursor, then ready.
    async fn take(&self, st: &mut State, new: &[Lease]) -> Result<()> {
        let started = Instant::now();
        self.refresh_maps(st).await?;
        let set: HashSet<u32> = new.iter().map(|l| l.bucket).collect();
        let mut cold: HashMap<i64, Vec<TileKey>> = HashMap::new();
        for (map_id, key) in self.store.all_tile_keys().await? {
            if set.contains(&bucket_of(map_id, key)) {
                cold.entry(map_id).or_default().push(key);
            }
        }
        for (map_id, keys) in cold {
            if let Some(map) = st.maps.get(&map_id) {
                map.set_cold(keys);
            }
        }
        let rows = self.store.buckets().await?;
        let floor = self.store.min_map_checkpoint().await?;
        let mut from = rows
            .iter()
            .filter(|r| set.contains(&r.bucket))
            .map(|r| r.checkpoint_seq.max(floor))
            .min()
            .unwrap_or(floor);
        let mask = mask_of(set.iter().copied());
        let mut replayed = 0;
        while from < st.cursor {
            let rows = self
                .store
                .log_range(from, st.cursor, mask, TAIL_LIMIT)
                .await?;
            let Some(last) = rows.last().map(|r| r.seq) else {
                break;
            };
            replayed += rows.len();
            let full = rows.len() == TAIL_LIMIT;
            self.apply(st, rows, &set, false).await?;
            if !full {
                break;
            }
            from = last;
        }
        let mut taken = Vec::new();
        for lease in new {
            if self.store.mark_ready(&self.config.node_id, *lease).await? {
                st.owned.insert(lease.bucket, *lease);
                taken.push(lease.bucket);
            } else {
                // Lost before it was ready: forget what the replay loaded.
                self.forget(&HashSet::from([lease.bucket]));
            }
        }
        self.metrics
            .cluster
            .buckets_acquired
            .inc_by(taken.len() as u64);
        self.metrics.cluster.buckets_held.set(st.owned.len() as i64);
        tracing::info!(
            buckets = ?taken,
            replayed,
            seconds = started.elapsed().as_secs_f64(),
            "buckets taken"
        );
        Ok(())
    }

    /// One tail query; returns whether it was full (more rows wait).
    async fn tail(&self, st: &mut State) -> Result<bool> {
        let head = self.store.max_seq().await?;
        let mut full = false;
        if head > st.cursor {
            if st.owned.is_empty() {
                st.cursor = head;
            } else {
                let set: HashSet<u32> = st.owned.keys().copied().collect();
                let rows = self
                    .store
                    .log_range(st.cursor, head, mask_of(set.iter().copied()), TAIL_LIMIT)
                    .await?;
                full = rows.len() == TAIL_LIMIT;
                let next = if full {
                    rows.last().map_or(head, |r| r.seq)
                } else {
                    head
                };
                self.apply(st, rows, &set, true).await?;
                st.cursor = next;
            }
        }
        self.cursor.store(st.cursor, Ordering::Release);
        self.metrics
            .cluster
            .lag_seq
            .set((head - st.cursor.min(head)) as i64);
        if st.cursor > st.published {
            self.store
                .publish_applied(&self.config.node_id, st.cursor)
                .await?;
            st.published = st.cursor;
            self.metrics.cluster.applied_seq.set(st.cursor as i64);
        }
        self.acks.local_applied(st.owned.keys().copied(), st.cursor);
        Ok(full)
    }

    async fn refresh_maps(&self, st: &mut State) -> Result<()> {
        super::maps::refresh(&self.store, &self.registry).await?;
        st.maps = self.registry.all().into_iter().map(|m| (m.id, m)).collect();
        Ok(())
    }

    /// Merges `rows` into the tiles of `buckets`, under the tile bound: clean tiles are
    /// evicted to make room, and with `may_checkpoint` (the buckets are held: not while they
    /// are being taken) changed ones after a checkpoint written at once.
    async fn apply(
        &self,
        st: &mut State,
        rows: Vec<LogRow>,
        buckets: &HashSet<u32>,
        may_checkpoint: bool,
    ) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        if rows.iter().any(|r| !st.maps.contains_key(&r.map_id)) {
            self.refresh_maps(st).await?;
        }
        let mut pending = Vec::with_capacity(rows.len());
        for row in rows {
            let map = st.maps.get(&row.map_id).cloned().ok_or_else(|| {
                ServerError::Corrupt(format!(
                    "upload {} names map id {}, which is not stored",
                    row.seq, row.map_id
                ))
            })?;
            // Covered by the map's checkpoint from a single-node run (maybe compacted).
            if row.seq > map.checkpoint_seq() {
                pending.push((map, row));
            }
        }
        let n = pending.len() as u64;
        let items = tokio::task::spawn_blocking(move || {
            pending
                .into_iter()
                .map(|(map, row)| {
                    Ok(MergeItem {
                        map,
                        update: row.update()?,
                        seq: row.seq,
                    })
                })
                .collect::<Result<Vec<_>>>()
        })
        .await
        .map_err(|e| ServerError::Serve(format!("decoding log rows failed: {e}")))??;
        let started = Instant::now();
        let bound = Bound {
            max_tiles: self.max_tiles,
            dirty: Dirty::Keep,
        };
        let maps: Vec<Arc<MapState>> = st.maps.values().cloned().collect();
        let workers = self.workers;
        let buckets = Arc::new(buckets.clone());
        let evicted = residency::merge_bounded(
            &self.store,
            &maps,
            items,
            bound,
            Duration::ZERO,
            &mut CheckpointForRoom {
                applier: self,
                st,
                may_checkpoint,
            },
            move |chunk: &mut [MergeItem]| {
                merge_batch_where(chunk, workers, &|map_id, key| {
                    buckets.contains(&bucket_of(map_id, key))
                })
            },
        )
        .await?;
        self.metrics.tiles_evicted.inc_by(evicted as u64);
        self.metrics
            .merge_batch
            .observe(started.elapsed().as_secs_f64());
        self.metrics.cluster.uploads_applied.inc_by(n);
        Ok(())
    }

    /// Writes a checkpoint now, after the one in flight if any (for room under the tile bound,
    /// and the last one when the node stops); whether one was written without error. A failure
    /// is logged: the tiles stay, over the bound until a later checkpoint.
    async fn checkpoint_now(&self, st: &mut State) -> bool {
        if let Some(w) = st.writing.take() {
            let done = w.await;
            self.checkpoint_done(st, done);
        }
        let Some(job) = self.checkpoint_job(st) else {
            return false;
        };
        let done = job.write().await;
        let ok = done.is_ok();
        self.checkpoint_done(st, Ok(done));
        ok
    }

    /// Collects a checkpoint of the buckets held: their changed tiles and, as the watermark,
    /// the cursor (every upload up to it is in those tiles). None when nothing changed.
    fn checkpoint_job(&self, st: &mut State) -> Option<CheckpointJob> {
        let mut taken: Vec<(Arc<MapState>, Vec<TileKey>)> = Vec::new();
        let mut cells: Vec<(u32, i64, TileKey, Arc<TileCell>)> = Vec::new();
        for map in self.registry.all() {
            let keys = map.take_dirty();
            if keys.is_empty() {
                continue;
            }
            let mut not_held = Vec::new();
            for (key, cell) in map.cells(keys.iter().copied()) {
                let b = bucket_of(map.id, key);
                if !cell.is_dirty() {
                    continue;
                }
                if st.owned.contains_key(&b) {
                    cells.push((b, map.id, key, cell));
                } else {
                    // A bucket being taken: written once it is held.
                    not_held.push(key);
                }
            }
            map.restore_dirty(not_held);
            taken.push((map, keys));
        }
        if cells.is_empty() && st.checkpointed_at == st.cursor {
            return None;
        }
        Some(CheckpointJob {
            store: self.store.clone(),
            node_id: self.config.node_id.clone(),
            lease_rows: self.lease_rows.clone(),
            leases: st.owned.values().copied().collect(),
            cells,
            taken,
            seq: st.cursor,
        })
    }

    /// Takes in a checkpoint's outcome: gives up the buckets it was fenced off.
    fn checkpoint_done(
        &self,
        st: &mut State,
        done: std::result::Result<Result<Checkpointed>, tokio::task::JoinError>,
    ) {
        let done = match done {
            Ok(Ok(done)) => done,
            Ok(Err(e)) => {
                tracing::warn!(error = %e, "cluster checkpoint failed; will retry");
                return;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cluster checkpoint task failed; will retry");
                return;
            }
        };
        self.metrics.tiles_checkpointed.inc_by(done.written as u64);
        st.checkpointed_at = st.checkpointed_at.max(done.seq);
        if !done.fenced.is_empty() {
            tracing::warn!(buckets = ?done.fenced, "checkpoint fenced off: these leases are no longer held; nothing of theirs was written");
            self.metrics
                .cluster
                .fenced_writes
                .inc_by(done.fenced.len() as u64);
            self.give_up(st, &done.fenced);
        }
    }
}

/// Room under the tile bound on a cluster node: changed tiles are written only by a fenced
/// checkpoint, so one is written at once (with `may_checkpoint`: the buckets are held), and
/// then the tiles it stored can go.
struct CheckpointForRoom<'a> {
    applier: &'a Applier,
    st: &'a mut State,
    may_checkpoint: bool,
}

impl residency::ShortOfRoom for CheckpointForRoom<'_> {
    async fn store_changed(&mut self) -> bool {
        if !self.may_checkpoint {
            return false;
        }
        // Even one that writes nothing new waits for the checkpoint in flight, whose tiles
        // can then go; a failed one leaves its tiles over the bound (logged).
        self.applier.checkpoint_now(self.st).await;
        true
    }
}
