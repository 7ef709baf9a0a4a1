//! Acknowledgement across nodes: an upload committed on any node is answered once, for every
//! bucket its tiles fall in, the bucket's lease is unexpired, ready, and its holder has
//! published an applied sequence number at or past the upload's. One task per node polls the
//! lease rows while uploads wait and shares what it read; the node's own applier reports the
//! buckets it holds directly.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{watch, Notify};

use super::partition::buckets_in;
use crate::store::{Store, LEASE_BUCKETS};

/// Time between polls of the lease rows while uploads wait.
const POLL: Duration = Duration::from_millis(2);

/// Per bucket, the sequence number up to which its ready holder has applied the log (0 when
/// the bucket has no live ready holder).
pub type AppliedView = Arc<[u64; LEASE_BUCKETS]>;

/// Shared by the upload handlers of a node.
pub struct Acks {
    view: watch::Receiver<AppliedView>,
    tx: watch::Sender<AppliedView>,
    /// The last view read from the database, and what this node's own applier applied to the
    /// buckets it holds ready: the view is their maximum per bucket.
    parts: std::sync::Mutex<([u64; LEASE_BUCKETS], [u64; LEASE_BUCKETS])>,
    waiting: AtomicUsize,
    wake: Notify,
    /// Woken after each local commit, so the local applier tails at once.
    pub committed: Notify,
}

impl Acks {
    /// Starts the poller; it stops when `stop` flips.
    pub fn start(store: Store, stop: watch::Receiver<bool>) -> Arc<Self> {
        let (tx, rx) = watch::channel(Arc::new([0; LEASE_BUCKETS]));
        let acks = Arc::new(Self {
            view: rx,
            tx,
            parts: std::sync::Mutex::new(([0; LEASE_BUCKETS], [0; LEASE_BUCKETS])),
            waiting: AtomicUsize::new(0),
            wake: Notify::new(),
            committed: Notify::new(),
        });
        tokio::spawn(poll_loop(store, acks.clone(), stop));
        acks
    }

    /// This node's applier has applied every upload up to `seq` to `held` (the buckets it
    /// holds ready; the others are cleared): waiters on them wake without a database poll.
    pub fn local_applied(&self, held: impl IntoIterator<Item = u32>, seq: u64) {
        let mut parts = self.parts.lock().unwrap_or_else(|e| e.into_inner());
        parts.1 = [0; LEASE_BUCKETS];
        for b in held {
            if let Some(v) = parts.1.get_mut(b as usize) {
                *v = seq;
            }
        }
        self.publish(&parts);
    }

    fn publish(&self, parts: &([u64; LEASE_BUCKETS], [u64; LEASE_BUCKETS])) {
        let mut view = [0u64; LEASE_BUCKETS];
        for (b, v) in view.iter_mut().enumerate() {
            *v = parts.0[b].max(parts.1[b]);
        }
        self.tx.send_replace(Arc::new(view));
    }

    /// Waits until every bucket of `mask` is applied up to `seq`, at most `within`; returns
    /// whether it was.
    pub async fn wait_applied(&self, mask: u64, seq: u64, within: Duration) -> bool {
        let applied = |view: &AppliedView| buckets_in(mask).all(|b| view[b as usize] >= seq);
        let mut view = self.view.clone();
        if applied(&view.borrow_and_update()) {
            return true;
        }
        self.waiting.fetch_add(1, Ordering::AcqRel);
        self.wake.notify_one();
        let deadline = Instant::now() + within;
        let done = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match tokio::time::timeout(left, view.changed()).await {
                Ok(Ok(())) => {
                    if applied(&view.borrow_and_update()) {
                        break true;
                    }
                }
                _ => break applied(&view.borrow()),
            }
        };
        self.waiting.fetch_sub(1, Ordering::AcqRel);
        done
    }
}

async fn poll_loop(store: Store, acks: Arc<Acks>, mut stop: watch::Receiver<bool>) {
    loop {
        if acks.waiting.load(Ordering::Acquire) == 0 {
            tokio::select! {
                _ = acks.wake.notified() => {}
                _ = crate::listener::stopped(&mut stop) => return,
            }
        }
        match store.buckets().await {
            Ok(rows) => {
                let mut view = [0u64; LEASE_BUCKETS];
                for r in rows {
                    if r.live && r.ready && (r.bucket as usize) < LEASE_BUCKETS {
                        view[r.bucket as usize] = r.applied_seq;
                    }
                }
                let mut parts = acks.parts.lock().unwrap_or_else(|e| e.into_inner());
                parts.0 = view;
                acks.publish(&parts);
            }
            Err(e) => tracing::debug!(error = %e, "reading the lease rows failed"),
        }
        tokio::select! {
            _ = tokio::time::sleep(POLL) => {}
            _ = crate::listener::stopped(&mut stop) => return,
        }
    }
}
