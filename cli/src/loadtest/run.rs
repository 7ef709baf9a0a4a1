//! Running a load test: vehicles send their routes' uploads (open loop: on a fixed schedule at
//! the total rate, each upload its own task, latency from the scheduled time; closed loop:
//! each vehicle sends its next upload when the last is answered), optionally fetch tiles, and
//! at the end everything not acknowledged is sent again until it is, so the server's count of
//! applied uploads must equal the distinct ids acknowledged (the loss check).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hdrhistogram::Histogram;
use hrmap_client::connection::{TileSelector, UploadAck, UploadRequest};
use hrmap_client::upload::Fusion;
use hrmap_client::{ClientError, MapConnection};
use hrmap_core::{Policy, TileKey};
use tokio::sync::Semaphore;
use tokio::time::Instant;

use super::adversary;
use super::cpu;
use super::drive;
use super::options::{LoadStrategy, LoadtestOptions, Mode};
use super::report::{LatencySummary, LoadReport, UploadCounts, VerifyCounts};
use super::world::{routes, Route, StreetGrid};
use crate::error::{CliError, Result};
use crate::progress::Progress;

/// Poses per route; vehicles share routes (`vehicle mod routes`) from different offsets.
const ROUTE_FRAMES: usize = 200;
/// Poses per route of compact uploads (1 km: five uploads a lap).
const COMPACT_ROUTE_FRAMES: usize = 1000;
/// Metres a vehicle drives between frames (the routes' spacing).
pub(super) const STEP_M: f64 = 1.0;
/// Longest wait for one answer.
const ATTEMPT_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the uploads not acknowledged during the run are sent again, at most.
const RESEND_DEADLINE: Duration = Duration::from_secs(30);
/// Most acknowledged ids kept for `--verify`.
const VERIFY_SAMPLE: usize = 500;

/// A new histogram of microseconds, 1 us to one hour, 3 significant digits.
fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid bounds")
}

/// What became of one attempt.
enum Outcome {
    Acked(UploadAck),
    /// The server refused it for load or availability (RESOURCE_EXHAUSTED, UNAVAILABLE).
    Rejected(ClientError),
    /// Anything else (transport errors, timeouts, other statuses).
    Failed(String),
}

fn classify(
    r: std::result::Result<hrmap_client::Result<UploadAck>, tokio::time::error::Elapsed>,
) -> Outcome {
    match r {
        Ok(Ok(ack)) => Outcome::Acked(ack),
        Ok(Err(
            e @ ClientError::Status {
                code: tonic::Code::ResourceExhausted | tonic::Code::Unavailable,
                ..
            },
        )) => Outcome::Rejected(e),
        Ok(Err(e)) => Outcome::Failed(e.to_string()),
        Err(_) => Outcome::Failed(format!("no answer in {ATTEMPT_TIMEOUT:?}")),
    }
}

/// Acknowledged uploads seen so far, and a uniform sample of them: `(vehicle, k, seq)`.
type Reservoir = (u64, Vec<(usize, u64, u64)>);

/// Nanoseconds since the Unix epoch, now.
pub(super) fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// Shared by every send of a run.
pub(super) struct Shared {
    pub(super) options: LoadtestOptions,
    pub(super) run_id: String,
    pub(super) routes: Vec<Arc<Route>>,
    /// Connections, `connections_per_server` per server, vehicles assigned round robin.
    conns: Vec<MapConnection>,
    pub(super) start: Instant,
    pub(super) measured_from: Instant,
    pub(super) end: Instant,
    /// The map's policy (what the compactor fuses by).
    pub(super) policy: Policy,
    /// Compact uploads: each vehicle's requests, upload `k` at index `k` (sent again as they
    /// were).
    pub(super) compact: Vec<Mutex<Vec<UploadRequest>>>,
    /// Frames driven in the measured interval (a metre each; after the warm-up).
    frames_measured: AtomicU64,
    /// The latest a frame of a driving vehicle was handled after its time, microseconds (a
    /// load generator that cannot keep up).
    pub(super) max_lag_us: AtomicU64,
    sent: AtomicU64,
    acked: AtomicU64,
    duplicates: AtomicU64,
    failed: AtomicU64,
    rejected: AtomicU64,
    acked_measured: AtomicU64,
    payload_bytes: AtomicU64,
    /// Request bytes (protobuf encoding) of the uploads sent.
    request_bytes: AtomicU64,
    latency: Mutex<Histogram<u64>>,
    reads: Mutex<Histogram<u64>>,
    /// Uploads not acknowledged during the run: `(vehicle, k)`.
    pending: Mutex<Vec<(usize, u64)>>,
    /// A reservoir of acknowledged uploads.
    sample: Mutex<Reservoir>,
    last_error: Mutex<Option<String>>,
    /// Tile versions each vehicle holds (its reads send them, as a real cache does).
    have: Vec<Mutex<HashMap<TileKey, u64>>>,
}

impl Shared {
    /// Counts a frame driven at `at` when it is in the measured interval.
    pub(super) fn drove(&self, at: Instant) {
        if at >= self.measured_from {
            self.frames_measured.fetch_add(1, Ordering::Relaxed);
        }
    }

    pub(super) fn request(&self, v: usize, k: u64) -> UploadRequest {
        if let LoadStrategy::Compact(_) = self.options.strategy {
            let sent = self.compact[v].lock().unwrap_or_else(|e| e.into_inner());
            return sent[k as usize].clone();
        }
        let route = &self.routes[v % self.routes.len()];
        // Vehicles sharing a route start spread along it.
        let offset = (v / self.routes.len()) * 37;
        let at = (offset + k as usize) % route.poses.len();
        UploadRequest {
            map: self.options.map.clone(),
            vehicle_id: format!("loadtest-v{v}"),
            upload_id: format!("{}-v{v}-{k}", self.run_id),
            timestamp_ns: now_ns(),
            pose: route.poses[at],
            raster: route.payloads[at].clone(),
            zstd: true,
            compact: false,
        }
    }

    pub(super) fn conn(&self, v: usize) -> MapConnection {
        self.conns[v % self.conns.len()].clone()
    }

    fn record(&self, h: &Mutex<Histogram<u64>>, since: Instant) {
        let us = since.elapsed().as_micros().max(1) as u64;
        let mut h = h.lock().unwrap_or_else(|e| e.into_inner());
        // Past the histogram's hour the value is clamped to it.
        h.saturating_record(us);
    }

    /// Sends upload `k` of vehicle `v`, scheduled at `scheduled`; then its reads.
    pub(super) async fn send(&self, v: usize, k: u64, scheduled: Instant) {
        let request = self.request(v, k);
        let pose = request.pose;
        self.sent.fetch_add(1, Ordering::Relaxed);
        self.payload_bytes
            .fetch_add(request.raster.len() as u64, Ordering::Relaxed);
        self.request_bytes
            .fetch_add(request.encoded_len() as u64, Ordering::Relaxed);
        let mut conn = self.conn(v);
        let outcome =
            classify(tokio::time::timeout(ATTEMPT_TIMEOUT, conn.send_upload(request)).await);
        let measured = scheduled >= self.measured_from;
        match outcome {
            Outcome::Acked(ack) => {
                if ack.duplicate {
                    self.duplicates.fetch_add(1, Ordering::Relaxed);
                } else {
                    self.acked.fetch_add(1, Ordering::Relaxed);
                }
                if measured {
                    self.record(&self.latency, scheduled);
                }
                // Throughput: acknowledgements that arrived within the measured window.
                let now = Instant::now();
                if now >= self.measured_from && now <= self.end {
                    self.acked_measured.fetch_add(1, Ordering::Relaxed);
                }
                self.keep_sample(v, k, ack.seq);
            }
            Outcome::Rejected(_) => {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                self.pending
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((v, k));
            }
            Outcome::Failed(e) => {
                self.failed.fetch_add(1, Ordering::Relaxed);
                self.pending
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((v, k));
                *self.last_error.lock().unwrap_or_else(|e| e.into_inner()) = Some(e);
            }
        }
        // Reads: floor((k + 1) F) - floor(k F) of them, so the average is exactly F.
        let f = self.options.reads_per_upload;
        let reads = ((k + 1) as f64 * f).floor() as u64 - (k as f64 * f).floor() as u64;
        for _ in 0..reads {
            let have: Vec<(TileKey, u64)> = self.have[v]
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .iter()
                .map(|(k, v)| (*k, *v))
                .collect();
            let t = Instant::now();
            let reply = tokio::time::timeout(
                ATTEMPT_TIMEOUT,
                conn.get_tiles(&self.options.map, &TileSelector::Pose(pose), &have),
            )
            .await;
            if let Ok(Ok(reply)) = reply {
                if t >= self.measured_from {
                    self.record(&self.reads, t);
                }
                let mut held = self.have[v].lock().unwrap_or_else(|e| e.into_inner());
                held.clear();
                held.extend(reply.versions);
            }
        }
    }

    fn keep_sample(&self, v: usize, k: u64, seq: u64) {
        let mut s = self.sample.lock().unwrap_or_else(|e| e.into_inner());
        s.0 += 1;
        let seen = s.0;
        if s.1.len() < VERIFY_SAMPLE {
            s.1.push((v, k, seq));
        } else {
            // Reservoir sampling with a cheap deterministic hash of the count.
            let slot = (seen.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) % seen;
            if (slot as usize) < VERIFY_SAMPLE {
                s.1[slot as usize] = (v, k, seq);
            }
        }
    }
}

/// The outcome of a load test.
#[derive(Debug)]
pub struct LoadOutcome {
    /// `report.json`'s contents.
    pub report: LoadReport,
    /// The latency histogram of acknowledged uploads after the warm-up, microseconds.
    pub latency: Histogram<u64>,
}

impl LoadOutcome {
    /// Whether the loss check passed (nothing acknowledged missing, every verified id a
    /// duplicate with its sequence number, no unexplained applied upload).
    pub fn passed(&self) -> bool {
        self.report.passed
    }
}

/// Creates map `name` with `policy` on `conn`'s server unless it is there (another creating it
/// meanwhile is fine).
pub(super) async fn create_map_if_missing(
    conn: &mut MapConnection,
    name: &str,
    policy: &Policy,
) -> Result<()> {
    match conn.get_map(name).await {
        Ok(_) => Ok(()),
        Err(ClientError::Status {
            code: tonic::Code::NotFound,
            ..
        }) => match conn.admin().create_map(name, policy).await {
            Ok(_)
            | Err(ClientError::Status {
                code: tonic::Code::AlreadyExists,
                ..
            }) => Ok(()),
            Err(e) => Err(e.into()),
        },
        Err(e) => Err(e.into()),
    }
}

/// Runs the load test (see the module docs).
pub async fn loadtest(options: &LoadtestOptions) -> Result<LoadOutcome> {
    options.validate()?;
    let mut conns = Vec::new();
    for url in &options.servers {
        for _ in 0..options.connections_per_server {
            conns.push(crate::connect(url).await?);
        }
    }
    // The map is made on every server that lacks it (on a cluster, the first creation is
    // seen by all and the others find it).
    for server in 0..options.servers.len() {
        let mut conn = conns[server * options.connections_per_server].clone();
        create_map_if_missing(&mut conn, &options.map, &Policy::recommended()).await?;
    }
    let mut admin = conns[0].clone();
    let info = admin.get_map(&options.map).await?;
    if let Some(reason) = info.quarantined {
        return Err(CliError::Config(format!(
            "map '{}' is quarantined: {reason}",
            options.map
        )));
    }
    let uploads_before = info.uploads;
    let grid = StreetGrid::new(options.area_m, 100.0)?;
    let frames = match options.strategy {
        LoadStrategy::EveryFrame => ROUTE_FRAMES,
        LoadStrategy::Compact(_) => COMPACT_ROUTE_FRAMES,
    };
    let routes = routes(
        &grid,
        options.vehicles.min(options.routes),
        frames,
        options.seed,
    )?;
    // Every-frame uploads at a speed: one a metre per vehicle.
    let rate_per_s = match options.speed_mps {
        Some(speed) => options.vehicles as f64 * speed / STEP_M,
        None => options.rate_per_s,
    };
    let run_id = format!(
        "lt{}-{}",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis()),
        std::process::id()
    );
    // Give every task its start time before the clock starts.
    let start = Instant::now() + Duration::from_millis(50);
    let shared = Arc::new(Shared {
        options: LoadtestOptions {
            rate_per_s,
            ..options.clone()
        },
        policy: info.policy,
        compact: (0..options.vehicles).map(|_| Mutex::default()).collect(),
        frames_measured: AtomicU64::new(0),
        max_lag_us: AtomicU64::new(0),
        run_id,
        routes,
        conns,
        start,
        measured_from: start + options.warmup,
        end: start + options.duration,
        sent: AtomicU64::new(0),
        acked: AtomicU64::new(0),
        duplicates: AtomicU64::new(0),
        failed: AtomicU64::new(0),
        rejected: AtomicU64::new(0),
        acked_measured: AtomicU64::new(0),
        payload_bytes: AtomicU64::new(0),
        request_bytes: AtomicU64::new(0),
        latency: Mutex::new(histogram()),
        reads: Mutex::new(histogram()),
        pending: Mutex::new(Vec::new()),
        sample: Mutex::new((0, Vec::new())),
        last_error: Mutex::new(None),
        have: (0..options.vehicles).map(|_| Mutex::default()).collect(),
    });
    let end = shared.end;
    let progress = Arc::new(Progress::new(
        "loadtest",
        "s",
        options.duration.as_secs(),
        options.progress,
    ));
    let monitor = {
        let (shared, progress) = (shared.clone(), progress.clone());
        tokio::spawn(async move {
            let mut last = (Instant::now(), 0u64);
            loop {
                tokio::time::sleep(Duration::from_millis(500)).await;
                let now = Instant::now();
                let acked = shared.acked.load(Ordering::Relaxed);
                let rate = (acked - last.1) as f64 / (now - last.0).as_secs_f64().max(1e-9);
                last = (now, acked);
                let p99 = shared
                    .latency
                    .lock()
                    .map(|h| h.value_at_quantile(0.99))
                    .unwrap_or(0);
                progress.set(now.saturating_duration_since(shared.start).as_secs());
                progress.message(format!("{rate:.0} acked/s, p99 {:.1} ms", p99 as f64 / 1e3));
                if now >= end {
                    break;
                }
            }
        })
    };
    // The servers' CPU time over the measured interval, from the end of the warm-up (before
    // the first upload when there is none) to the last answer, from their /metrics: a vehicle
    // behind its schedule still counts.
    let cpu_before = if options.metrics.is_empty() {
        None
    } else if options.warmup.is_zero() {
        Some(tokio::spawn(std::future::ready(
            cpu::total(&options.metrics).await,
        )))
    } else {
        let (urls, at) = (options.metrics.clone(), shared.measured_from);
        Some(tokio::spawn(async move {
            tokio::time::sleep_until(at).await;
            cpu::total(&urls).await
        }))
    };
    let adversaries = if options.adversaries > 0 {
        let map = format!("{}-adversary", options.map);
        let started = adversary::start(
            &shared.conns,
            &map,
            &info.policy,
            options.adversaries,
            (shared.measured_from, end),
        )
        .await?;
        Some(started)
    } else {
        None
    };
    let in_flight = Arc::new(Semaphore::new(options.max_in_flight));
    let mut vehicles = Vec::with_capacity(options.vehicles);
    for v in 0..options.vehicles {
        let (shared, in_flight) = (shared.clone(), in_flight.clone());
        vehicles.push(tokio::spawn(async move {
            if let LoadStrategy::Compact(fusion) = shared.options.strategy {
                return drive::drive(shared, v, fusion, in_flight).await;
            }
            match shared.options.mode {
                Mode::Open => {
                    let n = shared.options.vehicles as f64;
                    let interval = Duration::from_secs_f64(n / shared.options.rate_per_s);
                    let phase = Duration::from_secs_f64(v as f64 / shared.options.rate_per_s);
                    let mut k = 0u64;
                    loop {
                        let at = shared.start + phase + interval.mul_f64(k as f64);
                        if at >= end {
                            break;
                        }
                        tokio::time::sleep_until(at).await;
                        shared.drove(at);
                        let Ok(permit) = in_flight.clone().acquire_owned().await else {
                            break;
                        };
                        // Detached (a long run keeps no handle per upload); the permit it holds
                        // tells the end of the run when it is done.
                        let shared = shared.clone();
                        tokio::spawn(async move {
                            shared.send(v, k, at).await;
                            drop(permit);
                        });
                        k += 1;
                    }
                }
                Mode::Closed => {
                    tokio::time::sleep_until(shared.start).await;
                    let mut k = 0u64;
                    while Instant::now() < end {
                        shared.drove(Instant::now());
                        shared.send(v, k, Instant::now()).await;
                        k += 1;
                    }
                }
            }
            Ok(())
        }));
    }
    for v in vehicles {
        v.await.map_err(|source| CliError::Task {
            task: "a simulated vehicle",
            source,
        })??;
    }
    // Every send still in flight holds a permit: taking them all waits for the last answer.
    let _all_answered = in_flight
        .acquire_many(options.max_in_flight as u32)
        .await
        .map_err(|_| CliError::Config("the in-flight bound was closed".into()))?;
    let wall = start.elapsed();
    let server_cpu_s = match cpu_before {
        Some(before) => {
            let before = before.await.map_err(|source| CliError::Task {
                task: "the servers' CPU at the end of the warm-up",
                source,
            })??;
            Some(cpu::total(&options.metrics).await? - before)
        }
        None => None,
    };
    let _ = monitor.await;
    let adversary = match adversaries {
        Some((counts, mut tasks, cost, len)) => {
            while tasks.join_next().await.is_some() {}
            Some(counts.counts(options.adversaries, cost, len))
        }
        None => None,
    };
    progress.finish();

    // Everything not acknowledged is sent again (same id) until it is, load over: up to six
    // more attempts each, 64 at a time, within RESEND_DEADLINE in all.
    let pending = std::mem::take(&mut *shared.pending.lock().unwrap_or_else(|e| e.into_inner()));
    let (mut resent_new, mut resent_duplicate, mut unresolved) = (0u64, 0u64, 0u64);
    let resend_until = Instant::now() + RESEND_DEADLINE;
    let slots = Arc::new(Semaphore::new(64));
    let mut resends = tokio::task::JoinSet::new();
    for (v, k) in pending {
        let (shared, slots) = (shared.clone(), slots.clone());
        resends.spawn(async move {
            let _slot = slots.acquire_owned().await.ok()?;
            let mut backoff = hrmap_client::upload::Backoff::new(
                Duration::from_millis(50),
                Duration::from_secs(1),
            );
            for _ in 0..6 {
                if Instant::now() >= resend_until {
                    break;
                }
                let mut conn = shared.conn(v);
                let attempt = conn.send_upload(shared.request(v, k));
                match classify(tokio::time::timeout_at(resend_until, attempt).await) {
                    Outcome::Acked(ack) => return Some(ack.duplicate),
                    // A refusal's retry hint is honoured, as DESIGN.md asks of clients.
                    Outcome::Rejected(e) => tokio::time::sleep(backoff.next_delay_after(&e)).await,
                    Outcome::Failed(_) => tokio::time::sleep(backoff.next_delay()).await,
                }
            }
            None
        });
    }
    while let Some(r) = resends.join_next().await {
        match r {
            Ok(Some(true)) => resent_duplicate += 1,
            Ok(Some(false)) => resent_new += 1,
            _ => unresolved += 1,
        }
    }
    // Verify: acknowledged ids come back as duplicates with their sequence numbers.
    let mut verify = VerifyCounts::default();
    if options.verify {
        let sample = shared
            .sample
            .lock()
            .map(|s| s.1.clone())
            .unwrap_or_default();
        for (v, k, seq) in sample {
            verify.checked += 1;
            let mut conn = shared.conn(v);
            let ok = matches!(
                classify(tokio::time::timeout(ATTEMPT_TIMEOUT, conn.send_upload(shared.request(v, k))).await),
                Outcome::Acked(a) if a.duplicate && a.seq == seq
            );
            if !ok {
                verify.failed += 1;
            }
        }
    }
    let after = admin.get_map(&options.map).await?;
    let server_applied = after.uploads.saturating_sub(uploads_before);
    let acked = shared.acked.load(Ordering::Relaxed);
    let duplicates = shared.duplicates.load(Ordering::Relaxed);
    // Distinct ids the server acknowledged as stored (a run's ids are new, so a duplicate
    // answer means an earlier attempt of ours was stored).
    let expected = acked + duplicates + resent_new + resent_duplicate;
    let lost = expected.saturating_sub(server_applied);
    let unexplained = server_applied.saturating_sub(expected + unresolved);
    let sent = shared.sent.load(Ordering::Relaxed);
    let latency = shared
        .latency
        .lock()
        .map(|h| h.clone())
        .unwrap_or_else(|_| histogram());
    let reads = shared
        .reads
        .lock()
        .map(|h| h.clone())
        .unwrap_or_else(|_| histogram());
    let measured_s = (options.duration - options.warmup).as_secs_f64();
    let vehicle_km = shared.frames_measured.load(Ordering::Relaxed) as f64 * STEP_M / 1000.0;
    let cost = Cost::of(server_cpu_s, vehicle_km, options.vehicles, rate_per_s);
    let report = LoadReport {
        mode: options.mode.as_str().into(),
        upload_strategy: options.strategy.as_str().into(),
        compact_fusion: match options.strategy {
            LoadStrategy::Compact(Fusion::Exact) => Some("exact".into()),
            LoadStrategy::Compact(Fusion::Vote { .. }) => Some("vote".into()),
            LoadStrategy::EveryFrame => None,
        },
        speed_mps: cost.speed_mps,
        vehicle_km,
        server_cpu_s,
        server_cpu_ms_per_vehicle_km: cost.ms_per_vehicle_km,
        vehicles_per_server_core: cost.vehicles_per_core,
        max_schedule_lag_ms: shared.max_lag_us.load(Ordering::Relaxed) as f64 / 1e3,
        adversary,
        servers: options.servers.clone(),
        map: options.map.clone(),
        vehicles: options.vehicles,
        offered_rate_per_s: rate_per_s,
        duration_s: options.duration.as_secs_f64(),
        warmup_s: options.warmup.as_secs_f64(),
        wall_s: wall.as_secs_f64(),
        uploads: UploadCounts {
            sent,
            acked,
            duplicates,
            failed: shared.failed.load(Ordering::Relaxed),
            rejected: shared.rejected.load(Ordering::Relaxed),
            resent_acked: resent_new + resent_duplicate,
            unresolved,
            lost,
            unexplained,
        },
        throughput_per_s: shared.acked_measured.load(Ordering::Relaxed) as f64 / measured_s,
        latency_ms: LatencySummary::of(&latency),
        reads: (options.reads_per_upload > 0.0).then(|| LatencySummary::of(&reads)),
        payload_bytes_mean: shared.payload_bytes.load(Ordering::Relaxed) as f64
            / sent.max(1) as f64,
        bytes_per_upload: shared.request_bytes.load(Ordering::Relaxed) as f64 / sent.max(1) as f64,
        server_uploads_applied: server_applied,
        verify: options.verify.then_some(verify),
        last_error: shared.last_error.lock().ok().and_then(|e| e.clone()),
        passed: lost == 0 && unexplained == 0 && verify.failed == 0,
    };
    Ok(LoadOutcome { report, latency })
}

/// What the run cost the servers per vehicle-km, and what one core takes at that speed.
struct Cost {
    speed_mps: f64,
    ms_per_vehicle_km: Option<f64>,
    vehicles_per_core: Option<f64>,
}

impl Cost {
    /// From the servers' CPU seconds over the measured interval, the vehicle-km driven in it,
    /// and the vehicles' speed (`rate_per_s` frames a second over `vehicles`, a metre each).
    fn of(cpu_s: Option<f64>, vehicle_km: f64, vehicles: usize, rate_per_s: f64) -> Self {
        let speed_mps = rate_per_s * STEP_M / vehicles as f64;
        let ms_per_vehicle_km = cpu_s
            .filter(|_| vehicle_km > 0.0)
            .map(|s| s * 1000.0 / vehicle_km);
        // One core gives 1 s of CPU a second; a vehicle costs ms_per_km * speed / 1000 km/s.
        let vehicles_per_core = ms_per_vehicle_km
            .filter(|&ms| ms > 0.0)
            .map(|ms| 1000.0 / (ms * speed_mps / 1000.0));
        Self {
            speed_mps,
            ms_per_vehicle_km,
            vehicles_per_core,
        }
    }
}
