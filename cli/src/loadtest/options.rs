//! What a load test runs with.

use std::path::PathBuf;
use std::time::Duration;

use hrmap_client::upload::Fusion;

use crate::error::{CliError, Result};

/// How uploads are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Uploads are scheduled at the total rate whatever the server does; latency counts from
    /// the scheduled send time (no coordinated omission: a slow server shows its queueing).
    Open,
    /// Every vehicle sends its next upload when the last one is answered (fixed concurrency =
    /// vehicles): finds saturation; latency counts from the actual send.
    Closed,
}

impl Mode {
    /// `open` or `closed`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Open => "open",
            Self::Closed => "closed",
        }
    }
}

/// How the simulated vehicles upload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadStrategy {
    /// One upload per frame (each frame's rasterized window).
    EveryFrame,
    /// The vehicle library's compact uploads ([`hrmap_client::upload::Compactor`]), fused as
    /// given, sent every 200 m driven.
    Compact(Fusion),
}

impl LoadStrategy {
    /// `every-frame` or `compact`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::EveryFrame => "every-frame",
            Self::Compact(_) => "compact",
        }
    }
}

/// A load test.
#[derive(Debug, Clone)]
pub struct LoadtestOptions {
    /// Server URLs; vehicles are spread over them (`http://HOST:PORT`). The map's count is
    /// read from the first.
    pub servers: Vec<String>,
    /// The map (created with the recommended policy, `evidence`, when missing).
    pub map: String,
    /// Simulated vehicles.
    pub vehicles: usize,
    /// Total upload rate, per second (open loop; in closed mode an upper bound is not used).
    pub rate_per_s: f64,
    /// Length of the run.
    pub duration: Duration,
    /// The first part of the run left out of the figures (counted for the loss check).
    pub warmup: Duration,
    /// Side of the street grid the vehicles drive, metres.
    pub area_m: f64,
    /// Distinct routes (each rasterized once at start; vehicles share them, from different
    /// offsets): more routes cover more of the area.
    pub routes: usize,
    /// Tile fetches per upload (`GetTiles` at the upload's pose, as a real client fetches its
    /// priors; fractions are drawn).
    pub reads_per_upload: f64,
    /// Pacing.
    pub mode: Mode,
    /// Re-send a sample of the acknowledged ids at the end; each must come back as a duplicate
    /// with its original sequence number.
    pub verify: bool,
    /// Where `report.json` and `latency.png` go.
    pub out: Option<PathBuf>,
    /// gRPC connections per server (requests are multiplexed over them).
    pub connections_per_server: usize,
    /// Most uploads in flight at once (open loop); past it, sends wait (their latency still
    /// counts from the scheduled time).
    pub max_in_flight: usize,
    /// Show a progress bar with the live rate and p99 on stderr.
    pub progress: bool,
    /// Seed of the routes and of the fractional reads.
    pub seed: u64,
    /// How vehicles upload.
    pub strategy: LoadStrategy,
    /// Compact uploads: metres driven between uploads (the vehicle library's
    /// `CompactConfig::every_m`; `None`: its default, 200).
    pub compact_every_m: Option<f64>,
    /// The vehicles' speed, m/s: each drives a frame every metre (10 Hz at 10 m/s), and the
    /// rate follows from it (`rate_per_s` is not used). `None`: every-frame uploads at
    /// `rate_per_s` (compact uploads need a speed).
    pub speed_mps: Option<f64>,
    /// The servers' HTTP addresses (`http://HOST:PORT`), whose `/metrics` give their CPU time
    /// (`process_cpu_seconds_total`) over the run.
    pub metrics: Vec<String>,
    /// Adversaries sending the costliest accepted compact update as fast as they can
    /// ([`super::adversary`]), to a map of their own (`MAP-adversary`).
    pub adversaries: usize,
}

/// Most adversaries a run starts.
pub const MAX_ADVERSARIES: usize = 64;

/// Fastest speed a simulated vehicle drives, m/s.
pub const MAX_SPEED_MPS: f64 = 100.0;

/// Most routes a run generates (rasterizing them takes about 40 ms each at start).
pub const MAX_ROUTES: usize = 4096;

impl Default for LoadtestOptions {
    fn default() -> Self {
        Self {
            servers: vec!["http://127.0.0.1:50051".into()],
            map: "loadtest".into(),
            vehicles: 100,
            rate_per_s: 1000.0,
            duration: Duration::from_secs(10),
            warmup: Duration::from_secs(1),
            area_m: 2000.0,
            routes: 32,
            reads_per_upload: 0.0,
            mode: Mode::Open,
            verify: false,
            out: None,
            connections_per_server: 4,
            max_in_flight: 20_000,
            progress: false,
            seed: 1,
            strategy: LoadStrategy::EveryFrame,
            compact_every_m: None,
            speed_mps: None,
            metrics: Vec::new(),
            adversaries: 0,
        }
    }
}

impl LoadtestOptions {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(CliError::Config(m));
        if self.servers.is_empty() || self.servers.iter().any(|s| s.trim().is_empty()) {
            return bad("--server needs at least one URL (comma-separated)".into());
        }
        if self.vehicles == 0 || self.vehicles > 100_000 {
            return bad(format!(
                "--vehicles {} is outside 1..=100000",
                self.vehicles
            ));
        }
        if !(self.rate_per_s.is_finite() && self.rate_per_s > 0.0 && self.rate_per_s <= 1e6) {
            return bad(format!("--rate {} is outside (0, 1e6]", self.rate_per_s));
        }
        if self.duration.is_zero() || self.duration > Duration::from_secs(3600) {
            return bad("--duration-s must be in (0, 3600]".into());
        }
        if self.warmup >= self.duration {
            return bad(format!(
                "--warmup-s {} leaves nothing of --duration-s {} to measure",
                self.warmup.as_secs_f64(),
                self.duration.as_secs_f64()
            ));
        }
        if !(self.reads_per_upload.is_finite() && (0.0..=100.0).contains(&self.reads_per_upload)) {
            return bad(format!(
                "--reads-per-upload {} is outside [0, 100]",
                self.reads_per_upload
            ));
        }
        if !(self.area_m.is_finite() && (100.0..=1e6).contains(&self.area_m)) {
            return bad(format!("--area-m {} is outside [100, 1e6]", self.area_m));
        }
        if !(1..=MAX_ROUTES).contains(&self.routes) {
            return bad(format!(
                "--routes {} is outside 1..={MAX_ROUTES}",
                self.routes
            ));
        }
        if self.connections_per_server == 0 || self.max_in_flight == 0 {
            return bad("connections and in-flight bounds must be at least 1".into());
        }
        if let Some(v) = self.speed_mps {
            if !(v.is_finite() && v > 0.0 && v <= MAX_SPEED_MPS) {
                return bad(format!("--speed-mps {v} is outside (0, {MAX_SPEED_MPS}]"));
            }
        }
        if matches!(self.strategy, LoadStrategy::Compact(_)) {
            if self.speed_mps.is_none() {
                return bad(
                    "compact uploads need --speed-mps (they are sent every 200 m driven)".into(),
                );
            }
            if self.mode != Mode::Open {
                return bad("compact uploads are paced by the vehicles' speed: --mode open".into());
            }
        }
        if let Some(m) = self.compact_every_m {
            if !matches!(self.strategy, LoadStrategy::Compact(_)) {
                return bad("--compact-every-m goes with --upload-strategy compact".into());
            }
            if !(m.is_finite() && (1.0..=10_000.0).contains(&m)) {
                return bad(format!("--compact-every-m {m} is outside [1, 10000] m"));
            }
        }
        if self.speed_mps.is_some() && self.mode != Mode::Open {
            return bad("--speed-mps paces the vehicles: --mode open".into());
        }
        if let Some(url) = self
            .metrics
            .iter()
            .find(|u| crate::loadtest::cpu::address(u).is_none())
        {
            return bad(format!("--metrics {url}: expected http://HOST:PORT"));
        }
        if self.adversaries > MAX_ADVERSARIES {
            return bad(format!(
                "--adversaries {} is more than {MAX_ADVERSARIES}",
                self.adversaries
            ));
        }
        if self.max_in_flight > 1_000_000 {
            return bad(format!(
                "at most 1,000,000 uploads in flight, not {}",
                self.max_in_flight
            ));
        }
        Ok(())
    }
}
