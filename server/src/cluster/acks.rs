//! Acknowledgement across nodes: an upload committed on any node is answered once, for every
//! bucket its tiles fall in, the bucket's lease is unexpired, ready, and its holder has
//! published an applied sequence number at or past the upload's. One task per node polls the
//! lease rows while uploads wait and shares what it read.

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
    waiting: AtomicUsize,
    wake: Notify,
}

impl Acks {
    /// Starts the poller; it stops when `stop` flips.
    pub fn start(store: Store, stop: watch::Receiver<bool>) -> Arc<Self> {
        let (tx, rx) = watch::channel(Arc::new([0; LEASE_BUCKETS]));
        let acks = Arc::new(Self {
            view: rx,
            waiting: AtomicUsize::new(0),
            wake: Notify::new(),
        });
        tokio::spawn(poll_loop(store, acks.clone(), tx, stop));
        acks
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

async fn poll_loop(
    store: Store,
    acks: Arc<Acks>,
    tx: watch::Sender<AppliedView>,
    mut stop: watch::Receiver<bool>,
) {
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
                tx.send_replace(Arc::new(view));
            }
            Err(e) => tracing::debug!(error = %e, "reading the lease rows failed"),
        }
        tokio::select! {
            _ = tokio::time::sleep(POLL) => {}
            _ = crate::listener::stopped(&mut stop) => return,
        }
    }
}
