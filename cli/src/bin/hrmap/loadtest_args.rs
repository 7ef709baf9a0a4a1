//! `hrmap loadtest`: its arguments and the thin glue from them to `hrmap_cli::loadtest`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use hrmap_cli::loadtest::{self, LoadStrategy, LoadtestOptions, Mode};
use hrmap_client::upload::Fusion;

/// `hrmap loadtest`'s arguments.
#[derive(clap::Args)]
pub struct LoadtestArgs {
    /// Server URLs, comma-separated (http://HOST:PORT); vehicles are spread over them and
    /// the map's count is read from the first.
    #[arg(long, value_delimiter = ',', required = true)]
    pub server: Vec<String>,
    /// The map (created with the recommended policy, `evidence`, when missing).
    #[arg(long)]
    pub map: String,
    #[arg(long, default_value_t = 100)]
    pub vehicles: usize,
    /// Total uploads per second (open loop).
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    pub rate: f64,
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub duration_s: f64,
    /// Side of the street grid the vehicles drive, metres.
    #[arg(long, default_value_t = 2000.0, allow_negative_numbers = true)]
    pub area_m: f64,
    /// Distinct routes the vehicles share (each rasterized once at start, about 40 ms; more
    /// routes cover more of the area), at most 4096.
    #[arg(long, default_value_t = 32)]
    pub routes: usize,
    /// Seconds at the start left out of the figures (still loss-checked).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub warmup_s: f64,
    /// GetTiles at the upload's pose per upload (fractions drawn evenly), as clients fetch
    /// their priors.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub reads_per_upload: f64,
    /// open: a fixed schedule, latency from the scheduled send; closed: each vehicle sends
    /// when its last upload is answered.
    #[arg(long, default_value = "open")]
    pub mode: String,
    /// Re-send a sample of acknowledged ids at the end; each must come back a duplicate with
    /// its original sequence number.
    #[arg(long)]
    pub verify: bool,
    /// Write DIR/report.json and DIR/latency.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// gRPC connections per server.
    #[arg(long, default_value_t = 4)]
    pub connections: usize,
    /// Seed of the vehicles' routes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// every-frame (one upload per frame, the default) or compact (the vehicle library's
    /// compact uploads, every 200 m driven or --compact-every-m; needs --speed-mps).
    #[arg(long, default_value = "every-frame")]
    pub upload_strategy: String,
    /// compact: vote (the vehicles' default) or exact.
    #[arg(long)]
    pub compact_fusion: Option<String>,
    /// compact: metres driven between uploads [default: the vehicle library's, 200].
    #[arg(long, allow_negative_numbers = true)]
    pub compact_every_m: Option<f64>,
    /// The vehicles' speed, m/s (a frame each metre); instead of --rate, which it sets to
    /// vehicles x speed frames a second.
    #[arg(long, allow_negative_numbers = true)]
    pub speed_mps: Option<f64>,
    /// The servers' HTTP addresses, comma-separated (http://HOST:PORT): their /metrics give
    /// the servers' CPU time, reported per vehicle-km.
    #[arg(long, value_delimiter = ',')]
    pub metrics: Vec<String>,
    /// Also start N adversaries, each sending the costliest compact update the server accepts
    /// for its size as fast as it can, a new vehicle id each time, to the map MAP-adversary.
    #[arg(long, default_value_t = 0)]
    pub adversaries: usize,
}

fn seconds(flag: &str, s: f64) -> anyhow::Result<Duration> {
    if !(s.is_finite() && (0.0..=86_400.0).contains(&s)) {
        bail!("--{flag} {s} is not a number of seconds in [0, 86400]");
    }
    Ok(Duration::from_secs_f64(s))
}

/// Runs `hrmap loadtest`; fails (exit status 1) when the loss check does.
pub async fn run(args: LoadtestArgs) -> anyhow::Result<()> {
    let mode = match args.mode.as_str() {
        "open" => Mode::Open,
        "closed" => Mode::Closed,
        other => bail!("--mode {other}: expected open or closed"),
    };
    let strategy = match (
        args.upload_strategy.as_str(),
        args.compact_fusion.as_deref(),
    ) {
        ("every-frame", None) => LoadStrategy::EveryFrame,
        ("every-frame", Some(_)) => bail!("--compact-fusion goes with --upload-strategy compact"),
        ("compact", None | Some("vote")) => LoadStrategy::Compact(Fusion::Vote {
            settle: hrmap_client::upload::DEFAULT_SETTLE,
        }),
        ("compact", Some("exact")) => LoadStrategy::Compact(Fusion::Exact),
        ("compact", Some(other)) => bail!("--compact-fusion {other}: exact or vote"),
        (other, _) => bail!("--upload-strategy {other}: every-frame or compact"),
    };
    let options = LoadtestOptions {
        servers: args.server,
        map: args.map,
        vehicles: args.vehicles,
        rate_per_s: args.rate,
        duration: seconds("duration-s", args.duration_s)?,
        warmup: seconds("warmup-s", args.warmup_s)?,
        area_m: args.area_m,
        routes: args.routes,
        reads_per_upload: args.reads_per_upload,
        mode,
        verify: args.verify,
        out: args.out.clone(),
        connections_per_server: args.connections,
        progress: !args.quiet,
        seed: args.seed,
        strategy,
        compact_every_m: args.compact_every_m,
        speed_mps: args.speed_mps,
        metrics: args.metrics,
        adversaries: args.adversaries,
        ..LoadtestOptions::default()
    };
    let outcome = loadtest::loadtest(&options).await?;
    let r = &outcome.report;
    if let Some(dir) = &args.out {
        r.write(dir, &outcome.latency)?;
    }
    let u = &r.uploads;
    println!(
        "{} loop: {} sent, {} acked, {} rejected, {} failed ({} acked when resent, {} unresolved); \
         {:.0} acked/s; latency ms p50 {:.2} p90 {:.2} p99 {:.2} p999 {:.2} max {:.2}; \
         {:.0} bytes per upload; server applied {}, lost {}",
        r.mode,
        u.sent,
        u.acked + u.duplicates,
        u.rejected,
        u.failed,
        u.resent_acked,
        u.unresolved,
        r.throughput_per_s,
        r.latency_ms.p50,
        r.latency_ms.p90,
        r.latency_ms.p99,
        r.latency_ms.p999,
        r.latency_ms.max,
        r.bytes_per_upload,
        r.server_uploads_applied,
        u.lost
    );
    if let Some(v) = &r.verify {
        println!("verify: {} ids re-sent, {} not intact", v.checked, v.failed);
    }
    if let Some(a) = &r.adversary {
        println!(
            "adversaries: {} sent ({} B each, cost {} units), {} accepted, {} refused as too \
             costly, {} refused for load, {} failed",
            a.sent,
            a.update_payload_bytes,
            a.update_cost_units,
            a.accepted,
            a.refused_invalid,
            a.refused_exhausted,
            a.failed
        );
    }
    if let (Some(cpu_s), Some(ms)) = (r.server_cpu_s, r.server_cpu_ms_per_vehicle_km) {
        println!(
            "{} uploads: server CPU {cpu_s:.2} s over {:.2} vehicle-km, {ms:.2} ms per \
             vehicle-km; one server core takes {:.0} vehicles at {:.1} m/s",
            r.upload_strategy,
            r.vehicle_km,
            r.vehicles_per_server_core.unwrap_or(f64::INFINITY),
            r.speed_mps
        );
    }
    if u.unresolved > 0 && outcome.passed() {
        bail!(
            "{} uploads were never acknowledged (last error: {})",
            u.unresolved,
            r.last_error.as_deref().unwrap_or("none")
        );
    }
    if !outcome.passed() {
        bail!(
            "loss check failed: {} acknowledged uploads missing from the server's count, {} \
             counted beyond those acknowledged, {} verified ids not intact",
            u.lost,
            u.unexplained,
            r.verify.map_or(0, |v| v.failed)
        );
    }
    Ok(())
}
