//! Uploads that never block the caller: a bounded queue drained by one background task that
//! sends each upload with retries and exponential backoff, always under the same upload id (a
//! retry of an upload the server already committed is acknowledged as a duplicate and not
//! applied twice).
//!
//! Policy when the queue is full: the oldest queued upload is dropped (and counted in
//! [`UploadStats::dropped_full`]) to make room, because a fresh observation is worth more to
//! the map than a stale one; the upload being sent is never dropped. Uploads the server
//! rejects as invalid are not retried ([`UploadStats::rejected`]). Uploads are sent one at a
//! time in the order they were accepted, so a vehicle's uploads merge in its own order.
//! [`UploadQueue::shutdown`] flushes: it sends everything still queued, retrying until its
//! deadline, and counts what it had to give up in [`UploadStats::abandoned`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hrmap_core::{LocalRaster, Pose2};
use hrmap_proto::UploadRequest;
use tokio::sync::Notify;
use tokio::task::JoinHandle;

use crate::connection::MapConnection;
use crate::error::{ClientError, Result};
use crate::retry::Backoff;

/// An upload encoded for the wire (bit-packed, optionally zstd-compressed), ready to queue.
#[derive(Debug, Clone)]
pub struct EncodedUpload {
    pub(crate) request: UploadRequest,
}

impl EncodedUpload {
    /// Encodes `raster` with its pose and ids; `compress` applies zstd (level 1) to the
    /// 7,500 packed bytes.
    pub fn encode(
        map: &str,
        vehicle_id: &str,
        upload_id: &str,
        timestamp_ns: i64,
        pose: Pose2,
        raster: &LocalRaster,
        compress: bool,
    ) -> Self {
        let packed = raster.to_packed();
        let payload = if compress {
            hrmap_core::compress(&packed, 1)
        } else {
            packed
        };
        let ids = Ids {
            map,
            vehicle_id,
            upload_id,
        };
        ids.request(timestamp_ns, pose, payload, compress, false)
    }

    /// Encodes a compact update (zstd at `level`) with the pose and time of the last frame
    /// it fuses.
    pub fn encode_compact(
        map: &str,
        vehicle_id: &str,
        upload_id: &str,
        timestamp_ns: i64,
        pose: Pose2,
        update: &hrmap_core::CompactUpdate,
        level: i32,
    ) -> Self {
        let ids = Ids {
            map,
            vehicle_id,
            upload_id,
        };
        ids.request(timestamp_ns, pose, update.encode(level), true, true)
    }

    /// The upload id.
    pub fn upload_id(&self) -> &str {
        &self.request.upload_id
    }

    /// Bytes of the encoded raster.
    pub fn payload_len(&self) -> usize {
        self.request.raster.len()
    }

    /// Bytes of the whole request's protobuf encoding (raster, pose, ids, time).
    pub fn wire_len(&self) -> usize {
        self.request.encoded_len()
    }
}

/// Who sends an upload, to which map, under which id.
struct Ids<'a> {
    map: &'a str,
    vehicle_id: &'a str,
    upload_id: &'a str,
}

impl Ids<'_> {
    fn request(
        &self,
        timestamp_ns: i64,
        pose: Pose2,
        payload: Vec<u8>,
        zstd: bool,
        compact: bool,
    ) -> EncodedUpload {
        EncodedUpload {
            request: UploadRequest {
                map: self.map.to_owned(),
                vehicle_id: self.vehicle_id.to_owned(),
                upload_id: self.upload_id.to_owned(),
                timestamp_ns,
                pose,
                raster: payload.into(),
                zstd,
                compact,
            },
        }
    }
}

/// Size of the queue and patience of the retries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UploadQueueConfig {
    /// Uploads queued at most (besides the one being sent).
    pub capacity: usize,
    /// Nominal wait before the first retry; doubles on every failure, each wait jittered
    /// ([`crate::retry::Backoff`]) so a fleet does not retry in lockstep.
    pub initial_backoff: Duration,
    /// Longest wait between retries.
    pub max_backoff: Duration,
    /// Longest wait for one attempt's answer.
    pub attempt_timeout: Duration,
}

impl Default for UploadQueueConfig {
    /// 1,024 uploads (100 s at 10 Hz, about 1 MB), 50 ms to 2 s backoff, 10 s per attempt.
    fn default() -> Self {
        Self {
            capacity: 1024,
            initial_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
            attempt_timeout: Duration::from_secs(10),
        }
    }
}

/// What happened to an upload handed to [`UploadQueue::enqueue`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Enqueued {
    /// Queued.
    Accepted,
    /// Queued; the queue was full, so the oldest queued upload (this id) was dropped.
    DroppedOldest(String),
    /// Nothing queued: the frame was fused into the next compact upload.
    Fused,
    /// Nothing queued: the vehicle is read-only ([`crate::upload::UploadStrategy::ReadOnly`]).
    ReadOnly,
}

/// Counters of a queue.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UploadStats {
    /// Uploads accepted by `enqueue`.
    pub accepted: u64,
    /// Uploads the server acknowledged as applied now.
    pub applied: u64,
    /// Uploads the server acknowledged as applied before (a retry after a lost answer).
    pub duplicates: u64,
    /// Failed attempts that were retried.
    pub retries: u64,
    /// Oldest uploads dropped because the queue was full.
    pub dropped_full: u64,
    /// Uploads the server rejected as invalid (not retried).
    pub rejected: u64,
    /// Uploads given up at the shutdown deadline.
    pub abandoned: u64,
    /// Uploads queued or being sent now.
    pub pending: u64,
    /// Request bytes ([`EncodedUpload::wire_len`]) of every attempt sent, retries included.
    pub bytes_sent: u64,
    /// Request bytes of the uploads acknowledged (applied or duplicate), each counted once.
    pub bytes_acknowledged: u64,
}

struct State {
    queue: VecDeque<EncodedUpload>,
    in_flight: bool,
    /// Set by shutdown: send what is left until then, then give up.
    deadline: Option<Instant>,
    stats: UploadStats,
    last_error: Option<String>,
}

struct Shared {
    state: Mutex<State>,
    /// Wakes the worker: an upload was queued or shutdown began.
    wake: Notify,
    /// Wakes flushers: the queue became empty.
    drained: Notify,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // The worker never panics while holding the lock; recover the data if it did.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The bounded upload queue and its background sender.
pub struct UploadQueue {
    shared: Arc<Shared>,
    capacity: usize,
    worker: Option<JoinHandle<()>>,
}

impl UploadQueue {
    /// Starts the sender on the current tokio runtime.
    pub fn spawn(conn: MapConnection, config: UploadQueueConfig) -> Result<Self> {
        if config.capacity == 0 {
            return Err(ClientError::Config(
                "the upload queue needs room for at least one upload".into(),
            ));
        }
        if config.initial_backoff.is_zero() || config.max_backoff < config.initial_backoff {
            return Err(ClientError::Config(format!(
                "upload backoff must satisfy 0 < initial ({:?}) <= max ({:?})",
                config.initial_backoff, config.max_backoff
            )));
        }
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                queue: VecDeque::with_capacity(config.capacity),
                in_flight: false,
                deadline: None,
                stats: UploadStats::default(),
                last_error: None,
            }),
            wake: Notify::new(),
            drained: Notify::new(),
        });
        let worker = tokio::spawn(run_worker(conn, config, Arc::clone(&shared)));
        Ok(Self {
            shared,
            capacity: config.capacity,
            worker: Some(worker),
        })
    }

    /// Queues an upload without waiting: never blocks on the network. Fails only after
    /// shutdown began.
    pub fn enqueue(&self, upload: EncodedUpload) -> Result<Enqueued> {
        let mut st = self.shared.lock();
        if st.deadline.is_some() {
            return Err(ClientError::QueueClosed);
        }
        let mut outcome = Enqueued::Accepted;
        if st.queue.len() >= self.capacity {
            if let Some(old) = st.queue.pop_front() {
                st.stats.dropped_full += 1;
                outcome = Enqueued::DroppedOldest(old.request.upload_id);
            }
        }
        st.queue.push_back(upload);
        st.stats.accepted += 1;
        drop(st);
        self.shared.wake.notify_one();
        Ok(outcome)
    }

    /// Counters now.
    pub fn stats(&self) -> UploadStats {
        let st = self.shared.lock();
        UploadStats {
            pending: st.queue.len() as u64 + u64::from(st.in_flight),
            ..st.stats
        }
    }

    /// The last error an attempt met (for logs), if any.
    pub fn last_error(&self) -> Option<String> {
        self.shared.lock().last_error.clone()
    }

    /// Waits until everything queued so far has been answered, or `timeout`; returns
    /// whether the queue drained.
    pub async fn flush(&self, timeout: Duration) -> bool {
        let until = tokio::time::Instant::now() + timeout;
        loop {
            let drained = self.shared.drained.notified();
            tokio::pin!(drained);
            drained.as_mut().enable();
            {
                let st = self.shared.lock();
                if st.queue.is_empty() && !st.in_flight {
                    return true;
                }
            }
            if tokio::time::timeout_at(until, drained).await.is_err() {
                return false;
            }
        }
    }

    /// Stops accepting uploads, sends what is queued (retrying until `timeout`), and returns
    /// the final counters.
    pub async fn shutdown(mut self, timeout: Duration) -> UploadStats {
        self.shared.lock().deadline = Some(Instant::now() + timeout);
        self.shared.wake.notify_one();
        if let Some(worker) = self.worker.take() {
            // The worker honours the deadline; the grace covers one attempt in progress.
            let grace = timeout + Duration::from_secs(1);
            let _ = tokio::time::timeout(grace, worker).await;
        }
        self.stats()
    }
}

impl Drop for UploadQueue {
    /// Without a shutdown, the sender keeps draining in the background for up to 10 s.
    fn drop(&mut self) {
        let mut st = self.shared.lock();
        if st.deadline.is_none() {
            st.deadline = Some(Instant::now() + Duration::from_secs(10));
        }
        drop(st);
        self.shared.wake.notify_one();
    }
}

async fn run_worker(mut conn: MapConnection, config: UploadQueueConfig, shared: Arc<Shared>) {
    loop {
        let next = {
            let mut st = shared.lock();
            match st.queue.pop_front() {
                Some(u) => {
                    st.in_flight = true;
                    Some(u)
                }
                None if st.deadline.is_some() => break,
                None => None,
            }
        };
        let Some(upload) = next else {
            shared.drained.notify_waiters();
            shared.wake.notified().await;
            continue;
        };
        send_with_retries(&mut conn, &config, &shared, upload).await;
        let mut st = shared.lock();
        st.in_flight = false;
        let past_deadline = st.deadline.is_some_and(|d| Instant::now() >= d);
        if past_deadline {
            let left = st.queue.len() as u64;
            st.queue.clear();
            st.stats.abandoned += left;
        }
        let empty = st.queue.is_empty();
        drop(st);
        if empty {
            shared.drained.notify_waiters();
        }
    }
    shared.drained.notify_waiters();
}

async fn send_with_retries(
    conn: &mut MapConnection,
    config: &UploadQueueConfig,
    shared: &Shared,
    upload: EncodedUpload,
) {
    let mut backoff = Backoff::new(config.initial_backoff, config.max_backoff);
    let wire_len = upload.wire_len() as u64;
    loop {
        shared.lock().stats.bytes_sent += wire_len;
        let attempt = tokio::time::timeout(
            config.attempt_timeout,
            conn.send_upload(upload.request.clone()),
        )
        .await;
        let (error, wait) = match attempt {
            Ok(Ok(ack)) => {
                let mut st = shared.lock();
                st.stats.bytes_acknowledged += wire_len;
                if ack.duplicate {
                    st.stats.duplicates += 1;
                } else {
                    st.stats.applied += 1;
                }
                return;
            }
            Ok(Err(e)) if !e.is_transient() => {
                let mut st = shared.lock();
                st.stats.rejected += 1;
                st.last_error = Some(format!("upload {} rejected: {e}", upload.upload_id()));
                return;
            }
            Ok(Err(e)) => (e.to_string(), backoff.next_delay_after(&e)),
            Err(_) => (
                format!("no answer within {:?}", config.attempt_timeout),
                backoff.next_delay(),
            ),
        };
        {
            let mut st = shared.lock();
            st.last_error = Some(format!("upload {}: {error}", upload.upload_id()));
            match st.deadline {
                Some(d) if Instant::now() + wait >= d => {
                    st.stats.abandoned += 1;
                    return;
                }
                _ => st.stats.retries += 1,
            }
        }
        tokio::time::sleep(wait).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn upload(i: usize) -> EncodedUpload {
        let pose = Pose2::new(i as f64, 0.0, 0.0).unwrap();
        EncodedUpload::encode(
            "m",
            "car",
            &format!("u{i}"),
            0,
            pose,
            &LocalRaster::zeros(),
            true,
        )
    }

    #[tokio::test]
    async fn a_full_queue_drops_the_oldest_and_shutdown_counts_what_it_gave_up() {
        // Nothing listens on port 1: every attempt fails as unavailable.
        let conn = MapConnection::builder("http://127.0.0.1:1").lazy().unwrap();
        let config = UploadQueueConfig {
            capacity: 2,
            initial_backoff: Duration::from_millis(10),
            max_backoff: Duration::from_millis(20),
            attempt_timeout: Duration::from_secs(1),
        };
        let q = UploadQueue::spawn(conn, config).unwrap();
        // On this single-threaded runtime the sender has not run yet: all five are queued
        // before it takes one.
        let outcomes: Vec<Enqueued> = (0..5).map(|i| q.enqueue(upload(i)).unwrap()).collect();
        assert_eq!(
            outcomes,
            vec![
                Enqueued::Accepted,
                Enqueued::Accepted,
                Enqueued::DroppedOldest("u0".into()),
                Enqueued::DroppedOldest("u1".into()),
                Enqueued::DroppedOldest("u2".into()),
            ]
        );
        assert_eq!(q.stats().pending, 2);
        assert!(
            !q.flush(Duration::from_millis(100)).await,
            "nothing can be sent"
        );
        assert!(q.stats().retries > 0);
        assert!(q.last_error().unwrap().contains("upload u3"));
        let stats = q.shutdown(Duration::from_millis(100)).await;
        assert_eq!(
            (
                stats.accepted,
                stats.dropped_full,
                stats.abandoned,
                stats.applied,
                stats.pending
            ),
            (5, 3, 2, 0, 0)
        );
        // Every failed attempt sent the whole request; none was acknowledged.
        let wire = upload(3).wire_len() as u64;
        assert!(wire > upload(3).payload_len() as u64);
        assert!(
            stats.bytes_sent >= wire && stats.bytes_sent % wire == 0,
            "{stats:?}"
        );
        assert!(stats.bytes_sent <= (stats.retries + 2) * wire, "{stats:?}");
        assert_eq!(stats.bytes_acknowledged, 0);
    }

    #[tokio::test]
    async fn bad_configuration_is_refused() {
        let conn = MapConnection::builder("http://127.0.0.1:1").lazy().unwrap();
        let zero = UploadQueueConfig {
            capacity: 0,
            ..UploadQueueConfig::default()
        };
        assert!(UploadQueue::spawn(conn.clone(), zero).is_err());
        let backwards = UploadQueueConfig {
            initial_backoff: Duration::from_secs(3),
            max_backoff: Duration::from_secs(1),
            ..UploadQueueConfig::default()
        };
        assert!(UploadQueue::spawn(conn, backwards).is_err());
        assert!(MapConnection::builder("127.0.0.1:1").lazy().is_err());
    }
}
