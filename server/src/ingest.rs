//! The upload pipeline: a committer task writes batches of uploads in one transaction (group
//! commit: whatever arrived during the previous fsync forms the next batch), and a merger task
//! merges each committed batch, in commit order, then acknowledges it. Committing batch N+1
//! overlaps merging batch N.
//!
//! A commit whose outcome is unknown (the connection broke before `COMMIT` answered) is never
//! acknowledged. On PostgreSQL the committer then asks the database, once it answers again,
//! which of the batch's uploads are stored, and sends those to the merger (unanswered: their
//! clients retry and get a duplicate of the stored original), so the map in memory stays the
//! log's; on SQLite, or when the database does not answer within [`RESOLVE_TIMEOUT`], the
//! server stops and a restart replays the log.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::Update;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

use crate::cluster::acks::Acks;
use crate::error::{Result, ServerError};
use crate::fatal::Fatal;
use crate::merge::{merge_batch, MergeItem};
use crate::metrics::{Metrics, UploadResult};
use crate::residency;
use crate::state::{MapState, Registry};
use crate::store::{Committed, NewUpload, Store};

/// An upload waiting for its commit.
struct Job {
    map: Arc<MapState>,
    row: NewUpload,
    /// The decoded content of a window upload, or of a compact one that decoded into at most
    /// [`crate::compact_admission::KEEP_DECODED_RUNS`] runs; a larger compact one is decoded
    /// again from `row` when it merges, so that queued uploads hold little more than their
    /// payload.
    update: Option<Update>,
    /// `update`'s share of the queues' decoded budget, given back when the job is dropped.
    _decoded: Option<DecodedShare>,
    reply: oneshot::Sender<Result<Committed>>,
    received: Instant,
    /// Already answered (a commit of unknown outcome, resolved as stored): merged, not
    /// answered again nor counted.
    answered: bool,
}

enum Msg {
    Job(Box<Job>),
    Stop,
}

/// Handle to the pipeline.
#[derive(Clone)]
pub struct Ingest {
    tx: mpsc::Sender<Msg>,
    /// Bytes of decoded content the queued jobs hold.
    decoded: Arc<AtomicUsize>,
    max_decoded: usize,
}

/// A queued job's decoded bytes, counted in [`Ingest`]'s budget while it lives.
struct DecodedShare {
    held: Arc<AtomicUsize>,
    bytes: usize,
}

impl Drop for DecodedShare {
    fn drop(&mut self) {
        self.held.fetch_sub(self.bytes, Ordering::AcqRel);
    }
}

/// Tuning of the pipeline.
#[derive(Debug, Clone, Copy)]
pub struct IngestConfig {
    /// Most uploads per transaction.
    pub max_batch: usize,
    /// Most uploads waiting for the committer; one more is refused at once (RESOURCE_EXHAUSTED
    /// with a retry hint) instead of queueing without bound.
    pub max_queued: usize,
    /// Threads merging one batch.
    pub merge_workers: usize,
    /// Most decoded tiles in memory.
    pub max_tiles: usize,
    /// Most bytes of decoded content the queued uploads keep; beyond, an upload waits with
    /// its payload alone and is decoded again when it merges.
    pub max_decoded_bytes: usize,
    /// A cluster node: the owners of the partitions merge, this node acknowledges once they
    /// have (see [`Ingest::start`]'s `cluster`).
    pub cluster: bool,
}

/// How long a cluster node waits for the owners of an upload's buckets to apply it before it
/// answers UNAVAILABLE (the upload is stored; a retry is a duplicate once applied).
pub const CLUSTER_ACK_TIMEOUT: Duration = Duration::from_secs(20);

/// The wait a refused upload is told to take before it retries, milliseconds (about the
/// time the committer takes to work off a full queue at capacity).
pub const OVERLOAD_RETRY_AFTER_MS: u64 = 200;

/// How long the pipeline waits for the database to answer again after a commit of unknown
/// outcome (to resolve it) or a failed tile load (to merge a committed batch) before the
/// server stops (a restart replays the log).
pub const RESOLVE_TIMEOUT: Duration = Duration::from_secs(60);

/// Time between tries while waiting for the database.
const RETRY_INTERVAL: Duration = Duration::from_millis(250);

impl Ingest {
    /// Starts the tasks. `merged_seq` holds the highest sequence number stored (everything up
    /// to it is merged) and is advanced as batches merge. A commit whose outcome is unknown
    /// raises `fatal` (the server stops) on SQLite, or when PostgreSQL does not answer within
    /// [`RESOLVE_TIMEOUT`].
    pub fn start(
        store: Store,
        registry: Arc<Registry>,
        metrics: Arc<Metrics>,
        merged_seq: Arc<AtomicU64>,
        config: IngestConfig,
        fatal: Fatal,
        cluster: Option<Arc<Acks>>,
    ) -> (Self, JoinHandle<()>) {
        let (tx, rx) = mpsc::channel(config.max_queued.max(1));
        let (merge_tx, merge_rx) = mpsc::channel(2);
        let committer = tokio::spawn(commit_loop(
            store.clone(),
            metrics.clone(),
            rx,
            merge_tx,
            config,
            merged_seq.load(Ordering::Acquire),
            fatal.clone(),
        ));
        let merger = match cluster {
            None => tokio::spawn(merge_loop(
                store,
                registry,
                metrics,
                merged_seq,
                merge_rx,
                config,
                fatal.clone(),
            )),
            Some(acks) => tokio::spawn(ack_loop(acks, metrics, merge_rx)),
        };
        // A pipeline task that dies (a panic) stops the server: uploads would otherwise be
        // answered UNAVAILABLE forever while it reports ready.
        let handle = tokio::spawn(async move {
            if let Err(e) = committer.await {
                fatal.raise(format!("the commit task died: {e}"));
            }
            if let Err(e) = merger.await {
                fatal.raise(format!("the merge task died: {e}"));
            }
        });
        (
            Self {
                tx,
                decoded: Arc::new(AtomicUsize::new(0)),
                max_decoded: config.max_decoded_bytes,
            },
            handle,
        )
    }

    /// Commits and merges one upload (its decoded content `update` given for a window, None
    /// for a compact update, decoded from `row` when it merges); returns once it is durable
    /// and applied.
    pub async fn submit(
        &self,
        map: Arc<MapState>,
        row: NewUpload,
        update: Option<Update>,
    ) -> Result<Committed> {
        let (reply, rx) = oneshot::channel();
        let (update, decoded) = self.keep_decoded(update);
        let job = Job {
            map,
            row,
            update,
            _decoded: decoded,
            reply,
            received: Instant::now(),
            answered: false,
        };
        // Admission: a full queue refuses at once, so that past capacity the uploads accepted
        // keep a bounded wait and the refused ones learn it within microseconds.
        self.tx
            .try_send(Msg::Job(Box::new(job)))
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => ServerError::Overloaded {
                    what: "queued for commit",
                    limit: self.tx.max_capacity(),
                    retry_after_ms: OVERLOAD_RETRY_AFTER_MS,
                },
                mpsc::error::TrySendError::Closed(_) => ServerError::ShuttingDown,
            })?;
        rx.await.map_err(|_| ServerError::ShuttingDown)?
    }

    /// `update`, kept with its share of the decoded budget while the budget has room; else
    /// none (the job is decoded again from its payload when it merges).
    fn keep_decoded(&self, update: Option<Update>) -> (Option<Update>, Option<DecodedShare>) {
        let Some(update) = update else {
            return (None, None);
        };
        let bytes = update.decoded_bytes();
        let before = self.decoded.fetch_add(bytes, Ordering::AcqRel);
        let share = DecodedShare {
            held: self.decoded.clone(),
            bytes,
        };
        if before + bytes > self.max_decoded {
            return (None, None);
        }
        (Some(update), Some(share))
    }

    /// Stops after everything submitted so far is committed and merged.
    pub async fn stop(&self) {
        let _ = self.tx.send(Msg::Stop).await;
    }
}

async fn commit_loop(
    store: Store,
    metrics: Arc<Metrics>,
    mut rx: mpsc::Receiver<Msg>,
    merge_tx: mpsc::Sender<(Vec<Job>, Vec<Committed>)>,
    config: IngestConfig,
    // The highest sequence number stored: rows above it after a commit of unknown outcome are
    // that commit's.
    mut last_seq: u64,
    fatal: Fatal,
) {
    let mut stopping = false;
    while !stopping {
        let Some(first) = rx.recv().await else {
            break;
        };
        let mut batch = Vec::new();
        match first {
            Msg::Job(j) => batch.push(*j),
            Msg::Stop => stopping = true,
        }
        while batch.len() < config.max_batch {
            match rx.try_recv() {
                Ok(Msg::Job(j)) => batch.push(*j),
                Ok(Msg::Stop) => stopping = true,
                Err(_) => break,
            }
        }
        if batch.is_empty() {
            continue;
        }
        // Below the disk reserve nothing reaches the database.
        if let Err(reason) = store.disk().check_reserve() {
            tracing::warn!(%reason, uploads = batch.len(), "uploads refused");
            refuse(&metrics, batch, || ServerError::DiskReserve(reason.clone()));
            continue;
        }
        let rows: Vec<&NewUpload> = batch.iter().map(|j| &j.row).collect();
        let started = Instant::now();
        let result = store.commit_uploads(&rows).await;
        metrics.commit.observe(started.elapsed().as_secs_f64());
        metrics.commit_batch_size.observe(batch.len() as f64);
        match result {
            Ok(committed) => {
                last_seq = last_seq.max(max_new_seq(&committed).unwrap_or(0));
                if merge_tx.send((batch, committed)).await.is_err() {
                    break;
                }
            }
            Err(e) => {
                tracing::error!(error = %e, uploads = batch.len(), "group commit failed; nothing acknowledged");
                let msg = e.to_string();
                let unknown = matches!(e, ServerError::CommitUnknown(_));
                if !unknown {
                    refuse(&metrics, batch, || ServerError::CommitFailed(msg.clone()));
                    continue;
                }
                if !store.backend().resolves_unknown_commits() {
                    // The batch may be on disk without being merged: only a restart (replay)
                    // makes the map in memory the map on disk again.
                    refuse(&metrics, batch, || ServerError::CommitFailed(msg.clone()));
                    fatal.raise(msg);
                    break;
                }
                let batch = answer_unavailable(&metrics, batch, &msg);
                if config.cluster {
                    // The log is the truth and the owners apply whatever it holds: nothing
                    // to merge here; the clients' retries find out.
                    continue;
                }
                match resolve(&store, batch, last_seq).await {
                    Ok(Some((stored, committed))) => {
                        last_seq = last_seq.max(max_new_seq(&committed).unwrap_or(0));
                        tracing::warn!(
                            uploads = stored.len(),
                            "a commit of unknown outcome was stored; merging it"
                        );
                        if merge_tx.send((stored, committed)).await.is_err() {
                            break;
                        }
                    }
                    Ok(None) => tracing::warn!("a commit of unknown outcome stored nothing"),
                    Err(e) => {
                        fatal.raise(format!(
                            "a commit of unknown outcome could not be resolved: {e}"
                        ));
                        break;
                    }
                }
            }
        }
    }
}

/// The highest sequence number a batch stored.
fn max_new_seq(committed: &[Committed]) -> Option<u64> {
    committed
        .iter()
        .filter_map(|c| match c {
            Committed::New(seq) => Some(*seq),
            _ => None,
        })
        .max()
}

/// Answers every job of a batch UNAVAILABLE (a commit of unknown outcome) and keeps the jobs,
/// marked answered, for [`resolve`].
fn answer_unavailable(metrics: &Metrics, batch: Vec<Job>, msg: &str) -> Vec<Job> {
    batch
        .into_iter()
        .map(|mut job| {
            metrics.upload(UploadResult::Rejected);
            let (unused, _) = oneshot::channel();
            let reply = std::mem::replace(&mut job.reply, unused);
            let _ = reply.send(Err(ServerError::CommitInDoubt(msg.to_owned())));
            job.answered = true;
            job
        })
        .collect()
}

/// After a commit of unknown outcome: asks the database (retrying until it answers, at most
/// [`RESOLVE_TIMEOUT`]) which of the batch's uploads it stored, i.e. which ids now have a row
/// above `last_seq`. Returns those jobs (first occurrences, in commit order) with their
/// sequence numbers, or None when the commit stored nothing.
async fn resolve(
    store: &Store,
    batch: Vec<Job>,
    last_seq: u64,
) -> Result<Option<(Vec<Job>, Vec<Committed>)>> {
    let mut seen = std::collections::HashSet::new();
    let firsts: Vec<Job> = batch
        .into_iter()
        .filter(|j| seen.insert((j.row.map_id, j.row.upload_id.clone())))
        .collect();
    let keys: Vec<(i64, &str)> = firsts
        .iter()
        .map(|j| (j.row.map_id, j.row.upload_id.as_str()))
        .collect();
    let seqs = retry_for(RESOLVE_TIMEOUT, || store.stored_seqs(&keys, last_seq)).await?;
    let mut stored: Vec<(u64, Job)> = firsts
        .into_iter()
        .zip(seqs)
        .filter_map(|(job, seq)| seq.map(|s| (s, job)))
        .collect();
    if stored.is_empty() {
        return Ok(None);
    }
    stored.sort_by_key(|(seq, _)| *seq);
    let committed = stored.iter().map(|(seq, _)| Committed::New(*seq)).collect();
    Ok(Some((
        stored.into_iter().map(|(_, j)| j).collect(),
        committed,
    )))
}

/// Runs `f` until it succeeds or `within` has passed (then its last error), every
/// [`RETRY_INTERVAL`].
pub(crate) async fn retry_for<T, F, Fut>(within: Duration, mut f: F) -> Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T>>,
{
    let deadline = Instant::now() + within;
    loop {
        match f().await {
            Ok(v) => return Ok(v),
            Err(e) if Instant::now() >= deadline => return Err(e),
            Err(e) => {
                tracing::debug!(error = %e, "waiting for the database");
                tokio::time::sleep(RETRY_INTERVAL).await;
            }
        }
    }
}

/// Answers every job of a batch that was not stored with `error()`.
fn refuse(metrics: &Metrics, batch: Vec<Job>, error: impl Fn() -> ServerError) {
    for job in batch {
        metrics.upload(UploadResult::Rejected);
        let _ = job.reply.send(Err(error()));
    }
}

/// A cluster node's second stage: each committed upload is answered once the owners of its
/// buckets have applied it (the original, for a duplicate), or UNAVAILABLE after
/// [`CLUSTER_ACK_TIMEOUT`]. Uploads of a batch wait concurrently.
async fn ack_loop(
    acks: Arc<Acks>,
    metrics: Arc<Metrics>,
    mut rx: mpsc::Receiver<(Vec<Job>, Vec<Committed>)>,
) {
    let mut waits = tokio::task::JoinSet::new();
    while let Some((batch, committed)) = rx.recv().await {
        // The local applier tails at once instead of at its next poll.
        acks.committed.notify_one();
        for (job, c) in batch.into_iter().zip(committed) {
            if job.answered {
                continue;
            }
            let (acks, metrics) = (acks.clone(), metrics.clone());
            waits.spawn(async move {
                let result = match c {
                    Committed::Conflict(_) => Ok(c),
                    Committed::New(seq) | Committed::Duplicate(seq) => {
                        let started = Instant::now();
                        if acks
                            .wait_applied(job.row.buckets, seq, CLUSTER_ACK_TIMEOUT)
                            .await
                        {
                            metrics
                                .cluster
                                .ack_wait
                                .observe(started.elapsed().as_secs_f64());
                            Ok(c)
                        } else {
                            Err(ServerError::NotYetApplied {
                                waited_s: CLUSTER_ACK_TIMEOUT.as_secs(),
                            })
                        }
                    }
                };
                metrics.upload(match &result {
                    Ok(Committed::New(_)) => UploadResult::Accepted,
                    Ok(Committed::Duplicate(_)) => UploadResult::Duplicate,
                    _ => UploadResult::Rejected,
                });
                if result.is_ok() {
                    metrics
                        .upload_latency
                        .observe(job.received.elapsed().as_secs_f64());
                }
                let _ = job.reply.send(result);
            });
        }
        // Reap the finished waits so the set stays small.
        while waits.try_join_next().is_some() {}
    }
    while waits.join_next().await.is_some() {}
}

/// Whether a newly committed job holds only its payload.
fn needs_decoding(batch: &[Job], committed: &[Committed]) -> bool {
    batch
        .iter()
        .zip(committed)
        .any(|(job, c)| matches!(c, Committed::New(_)) && job.update.is_none())
}

/// Decodes the content of the newly committed jobs that hold only their payload (compact
/// updates); the seq and error of one that does not decode.
#[allow(clippy::type_complexity)]
fn decode_new(
    mut batch: Vec<Job>,
    committed: Vec<Committed>,
) -> std::result::Result<(Vec<Job>, Vec<Committed>), (u64, hrmap_core::CoreError)> {
    for (job, c) in batch.iter_mut().zip(&committed) {
        if let (Committed::New(seq), None) = (*c, &job.update) {
            let row = &job.row;
            let voter = hrmap_core::Voter::of(&row.vehicle_id, row.timestamp_ns);
            let update = Update::decode(row.pose, &row.raster, row.raster_zstd, row.compact, voter)
                .map_err(|e| (seq, e))?;
            job.update = Some(update);
        }
    }
    Ok((batch, committed))
}

async fn merge_loop(
    store: Store,
    registry: Arc<Registry>,
    metrics: Arc<Metrics>,
    merged_seq: Arc<AtomicU64>,
    mut rx: mpsc::Receiver<(Vec<Job>, Vec<Committed>)>,
    config: IngestConfig,
    fatal: Fatal,
) {
    while let Some((batch, committed)) = rx.recv().await {
        let started = Instant::now();
        // The compact updates of the batch that were not kept decoded are decoded again, on
        // the blocking pool (their cost was bounded when they were received); a batch without
        // any skips the pool.
        let decoded = if needs_decoding(&batch, &committed) {
            tokio::task::spawn_blocking(move || decode_new(batch, committed)).await
        } else {
            Ok(Ok((batch, committed)))
        };
        let (batch, committed) = match decoded {
            Ok(Ok(done)) => done,
            // Checked when it was received: only a restart (replay) can tell more.
            Ok(Err((seq, e))) => {
                fatal.raise(format!("upload {seq} no longer decodes: {e}"));
                return;
            }
            Err(e) => {
                fatal.raise(format!("decoding a batch failed: {e}"));
                return;
            }
        };
        let mut replies = Vec::with_capacity(batch.len());
        let mut items = Vec::with_capacity(batch.len());
        for (job, c) in batch.into_iter().zip(&committed) {
            replies.push((job.reply, job.received, job.answered));
            if let (Committed::New(seq), Some(update)) = (*c, job.update) {
                items.push(MergeItem {
                    map: job.map,
                    update,
                    seq,
                });
            }
        }
        // Under the tile bound, in chunks that each first load the tiles it needs from the
        // store. The batch is committed: a load waits for the database (it may be
        // restarting); past the wait, or if a merge fails, only a restart (replay) merges the
        // batch, and its uploads are not acknowledged.
        let bound = residency::Bound {
            max_tiles: config.max_tiles,
            dirty: residency::Dirty::Write,
        };
        let workers = config.merge_workers;
        let merged = residency::merge_bounded(
            &store,
            &registry.all(),
            items,
            bound,
            RESOLVE_TIMEOUT,
            &mut residency::EvictionWrites,
            move |chunk: &mut [MergeItem]| merge_batch(chunk, workers),
        )
        .await;
        match merged {
            Ok(n) => {
                metrics.tiles_evicted.inc_by(n as u64);
            }
            Err(e) => {
                fatal.raise(format!("merging a batch failed: {e}"));
                return;
            }
        }
        metrics.merge_batch.observe(started.elapsed().as_secs_f64());
        if let Some(max) = max_new_seq(&committed) {
            merged_seq.fetch_max(max, Ordering::AcqRel);
        }
        for ((reply, received, answered), c) in replies.into_iter().zip(committed) {
            if answered {
                continue;
            }
            metrics.upload(match c {
                Committed::New(_) => UploadResult::Accepted,
                Committed::Duplicate(_) => UploadResult::Duplicate,
                Committed::Conflict(_) => UploadResult::Rejected,
            });
            metrics
                .upload_latency
                .observe(received.elapsed().as_secs_f64());
            let _ = reply.send(Ok(c));
        }
        match residency::evict(
            &store,
            &registry.all(),
            config.max_tiles,
            residency::Dirty::Write,
        )
        .await
        {
            Ok(n) => {
                metrics.tiles_evicted.inc_by(n as u64);
            }
            // The tiles stay in memory; the next batch tries again.
            Err(e) => tracing::warn!(error = %e, "tile eviction failed"),
        }
    }
}
