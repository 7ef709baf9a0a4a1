//! The upload pipeline: a committer task writes batches of uploads in one transaction (group
//! commit: whatever arrived during the previous fsync forms the next batch), and a merger task
//! merges each committed batch, in commit order, then acknowledges it. Committing batch N+1
//! overlaps merging batch N.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use hrmap_core::PixelMasks;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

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
    masks: PixelMasks,
    reply: oneshot::Sender<Result<Committed>>,
    received: Instant,
}

enum Msg {
    Job(Box<Job>),
    Stop,
}

/// Handle to the pipeline.
#[derive(Clone)]
pub struct Ingest {
    tx: mpsc::Sender<Msg>,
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
    /// Most decoded tiles kept in memory between batches (None: no bound).
    pub max_tiles: Option<usize>,
}

/// The wait a refused upload is told to take before it retries, milliseconds (about the
/// time the committer takes to work off a full queue at capacity).
pub const OVERLOAD_RETRY_AFTER_MS: u64 = 200;

impl Ingest {
    /// Starts the tasks. `merged_seq` is advanced once every upload up to it is merged.
    /// A commit whose outcome is unknown raises `fatal` (the server stops).
    pub fn start(
        store: Store,
        registry: Arc<Registry>,
        metrics: Arc<Metrics>,
        merged_seq: Arc<AtomicU64>,
        config: IngestConfig,
        fatal: Fatal,
    ) -> (Self, JoinHandle<()>) {
        let (tx, rx) = mpsc::channel(config.max_queued.max(1));
        let (merge_tx, merge_rx) = mpsc::channel(2);
        let committer = tokio::spawn(commit_loop(
            store.clone(),
            metrics.clone(),
            rx,
            merge_tx,
            config,
            fatal.clone(),
        ));
        let merger = tokio::spawn(merge_loop(
            store,
            registry,
            metrics,
            merged_seq,
            merge_rx,
            config,
            fatal.clone(),
        ));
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
        (Self { tx }, handle)
    }

    /// Commits and merges one upload; returns once it is durable and applied.
    pub async fn submit(
        &self,
        map: Arc<MapState>,
        row: NewUpload,
        masks: PixelMasks,
    ) -> Result<Committed> {
        let (reply, rx) = oneshot::channel();
        let job = Job {
            map,
            row,
            masks,
            reply,
            received: Instant::now(),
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
                if merge_tx.send((batch, committed)).await.is_err() {
                    break;
                }
            }
            Err(e) => {
                tracing::error!(error = %e, uploads = batch.len(), "group commit failed; nothing acknowledged");
                let msg = e.to_string();
                let unknown = matches!(e, ServerError::CommitUnknown(_));
                refuse(&metrics, batch, || ServerError::CommitFailed(msg.clone()));
                if unknown {
                    // The batch may be on disk without being merged: only a restart (replay)
                    // makes the map in memory the map on disk again.
                    fatal.raise(msg);
                    break;
                }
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
        let mut replies = Vec::with_capacity(batch.len());
        let mut items = Vec::with_capacity(batch.len());
        for (job, c) in batch.into_iter().zip(&committed) {
            replies.push((job.reply, job.received));
            if let Committed::New(seq) = *c {
                items.push(MergeItem {
                    map: job.map,
                    pose: job.row.pose,
                    masks: job.masks,
                    seq,
                });
            }
        }
        if config.max_tiles.is_some() {
            if let Err(e) = residency::load_for_merge(&store, &items).await {
                // Committed but not merged: only a restart (replay) merges the batch. Its
                // uploads are not acknowledged.
                fatal.raise(format!("loading tiles for a merge failed: {e}"));
                return;
            }
        }
        let merged =
            tokio::task::spawn_blocking(move || merge_batch(&mut items, config.merge_workers))
                .await;
        if let Err(e) = merged {
            // The batch is committed but its merge is unknown: only a restart (replay) makes
            // the map in memory the map on disk again. Its uploads are not acknowledged.
            fatal.raise(format!("a merge failed: {e}"));
            return;
        }
        metrics.merge_batch.observe(started.elapsed().as_secs_f64());
        if let Some(max) = committed
            .iter()
            .filter_map(|c| match c {
                Committed::New(seq) => Some(*seq),
                _ => None,
            })
            .max()
        {
            merged_seq.fetch_max(max, Ordering::AcqRel);
        }
        for ((reply, received), c) in replies.into_iter().zip(committed) {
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
        if let Some(max_tiles) = config.max_tiles {
            match residency::evict(&store, &registry.all(), max_tiles).await {
                Ok(n) => {
                    metrics.tiles_evicted.inc_by(n as u64);
                }
                // The tiles stay in memory; the next batch tries again.
                Err(e) => tracing::warn!(error = %e, "tile eviction failed"),
            }
        }
    }
}
