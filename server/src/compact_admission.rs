//! What a compact upload may cost the server (DESIGN.md "Compact uploads", "What a compact
//! update may cost"): its cost, read from its headers before any decoding
//! ([`hrmap_core::CompactUpdate::cost`]), is bounded per request in proportion to its size on
//! the wire ([`check_request_cost`]: `INVALID_ARGUMENT` past it) and charged to the vehicle's
//! budget (`crate::limits`); the decode then runs on a bounded pool of threads of its own, off
//! the async runtime and at a lower priority ([`DecodePool`]), so costly uploads wait among
//! themselves and never hold the runtime's workers, or the cores, from other calls.

use hrmap_core::{CompactCost, COST_FLOOR, COST_PER_BYTE};

use crate::error::{Result, ServerError};

/// Uploads that may wait for each decoding thread; one more is refused at once.
pub const WAITING_PER_WORKER: usize = 64;
/// A compact update decoded into at most this many runs (12 bytes each) waits for its merge
/// decoded; a larger one is decoded again when it merges.
pub const KEEP_DECODED_RUNS: usize = 16_384;

/// Whether `update` is kept decoded until it merges ([`KEEP_DECODED_RUNS`]).
pub fn keep_decoded(update: &hrmap_core::CompactUpdate) -> bool {
    let mut runs = 0usize;
    for t in &update.tiles {
        match &t.index {
            hrmap_core::TileIndex::Runs(r) => runs += r.len(),
            hrmap_core::TileIndex::Dense(_) => return false,
        }
    }
    runs <= KEEP_DECODED_RUNS
}

/// The most cost units beyond its tiles' a compact payload of `payload_len` bytes may have.
pub fn max_request_cost(payload_len: usize) -> u64 {
    CompactCost::bound(payload_len)
}

/// Refuses a compact upload whose cost its size does not warrant.
pub fn check_request_cost(cost: CompactCost, payload_len: usize) -> Result<()> {
    let beyond = cost.beyond_tiles();
    if !cost.within_bound(payload_len) {
        return Err(ServerError::InvalidArgument(format!(
            "raster: this compact update costs {} cost units to decode ({beyond} beyond its {} \
             tiles), more than its {payload_len} bytes allow ({COST_FLOOR} plus {COST_PER_BYTE} \
             per byte); send format 3, which costs what it lists, or fewer tiles per update",
            cost.units, cost.tiles
        )));
    }
    Ok(())
}

/// The scheduling priority (nice value) of the decoding threads: under contention the async
/// runtime, the merger and the database writer, which answer every other call, run first,
/// so costly updates wait among themselves (they are charged before, and bounded per
/// request). A decode that has a core to itself runs at full speed.
pub const DECODE_NICE: i32 = 10;

type Job = Box<dyn FnOnce() + Send>;

/// The threads compact updates are decoded on: `workers` threads of their own (named
/// `hrmap-decode`, at [`DECODE_NICE`]), and at most [`WAITING_PER_WORKER`] uploads per thread
/// waiting for them. The threads end when the pool is dropped.
pub struct DecodePool {
    jobs: std::sync::mpsc::Sender<Job>,
    waiting: tokio::sync::Semaphore,
    max_waiting: usize,
}

impl DecodePool {
    /// A pool of `workers` threads (0: half the cores, at least 1).
    pub fn new(workers: usize) -> Self {
        let workers = if workers == 0 {
            (std::thread::available_parallelism().map_or(1, |n| n.get()) / 2).max(1)
        } else {
            workers
        };
        let (jobs, queue) = std::sync::mpsc::channel::<Job>();
        let queue = std::sync::Arc::new(std::sync::Mutex::new(queue));
        for _ in 0..workers {
            let queue = queue.clone();
            std::thread::Builder::new()
                .name("hrmap-decode".into())
                .spawn(move || {
                    lower_priority();
                    loop {
                        let job = queue.lock().unwrap_or_else(|e| e.into_inner()).recv();
                        match job {
                            Ok(job) => job(),
                            Err(_) => break,
                        }
                    }
                })
                .expect("a decode thread starts");
        }
        let max_waiting = workers * (WAITING_PER_WORKER + 1);
        Self {
            jobs,
            waiting: tokio::sync::Semaphore::new(max_waiting),
            max_waiting,
        }
    }

    /// Runs `work` on the pool, or refuses at once (`RESOURCE_EXHAUSTED` with a retry hint)
    /// when as many uploads as the pool takes are already waiting or running.
    pub async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T> {
        // A place among the uploads waiting or decoding, held until the answer.
        let _place = self
            .waiting
            .try_acquire()
            .map_err(|_| ServerError::Overloaded {
                what: "waiting for a compact decode",
                limit: self.max_waiting,
                retry_after_ms: crate::ingest::OVERLOAD_RETRY_AFTER_MS,
            })?;
        let (done, result) = tokio::sync::oneshot::channel();
        let job: Job = Box::new(move || {
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
            let _ = done.send(outcome);
        });
        if self.jobs.send(job).is_err() {
            return Err(ServerError::Serve(
                "the compact decode pool is closed".into(),
            ));
        }
        match result.await {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(_)) => Err(ServerError::Serve("a compact decode panicked".into())),
            Err(_) => Err(ServerError::Serve(
                "the compact decode pool is closed".into(),
            )),
        }
    }
}

/// Sets the calling thread's nice value to [`DECODE_NICE`] (Linux: per thread). Raising it
/// needs no privilege; where it fails the thread decodes at the normal priority.
#[allow(unsafe_code)]
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority and gettid take and return plain integers; no memory is shared.
    unsafe {
        let tid = libc::gettid();
        if libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, DECODE_NICE) != 0 {
            tracing::debug!("the decode threads keep the normal priority");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_request_bound_grows_with_the_payload() {
        assert_eq!(max_request_cost(0), COST_FLOOR);
        assert_eq!(max_request_cost(1000), 68_096);
        let cost = |units| CompactCost { tiles: 2, units };
        let tiles = 2 * hrmap_core::TILE_COST;
        check_request_cost(cost(tiles + 68_096), 1000).unwrap();
        let e = check_request_cost(cost(tiles + 68_097), 1000).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e}");
        assert!(e.to_string().contains("68097 beyond its 2 tiles"), "{e}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_pool_runs_at_most_its_workers_and_refuses_past_its_queue() {
        let pool = std::sync::Arc::new(DecodePool::new(1));
        let (release, wait) = std::sync::mpsc::channel::<()>();
        let wait = std::sync::Arc::new(std::sync::Mutex::new(wait));
        let mut held = Vec::new();
        for _ in 0..=WAITING_PER_WORKER {
            let (pool, wait) = (pool.clone(), wait.clone());
            held.push(tokio::spawn(async move {
                pool.run(move || wait.lock().unwrap().recv().unwrap())
                    .await
                    .unwrap()
            }));
        }
        // Give the tasks their places, then one more is refused.
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        let e = pool.run(|| ()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        for _ in 0..held.len() {
            release.send(()).unwrap();
        }
        for h in held {
            h.await.unwrap();
        }
        pool.run(|| ()).await.unwrap();
    }
}
