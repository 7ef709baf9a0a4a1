//! `hrmap-ros2`: the bridge node (the library's [`hrmap_ros2::run`]) from the command line;
//! stops on SIGINT or SIGTERM after flushing its uploads.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use hrmap_c::options::{
    self, HRMAP_UPLOAD_COMPACT_EXACT, HRMAP_UPLOAD_COMPACT_VOTE, HRMAP_UPLOAD_EVERY_FRAME,
    HRMAP_UPLOAD_READ_ONLY,
};
use hrmap_ros2::{BridgeConfig, PoseType};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Strategy {
    /// Every raster one upload.
    EveryFrame,
    /// Rasters fused by vote into a compact upload every --compact-every-m (the default).
    CompactVote,
    /// Rasters composed exactly into a compact upload every --compact-every-m.
    CompactExact,
    /// Nothing uploaded: priors only.
    ReadOnly,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PoseArg {
    /// geometry_msgs/PoseStamped.
    PoseStamped,
    /// nav_msgs/Odometry.
    Odometry,
}

/// Bridges a ROS 2 vehicle to an HRMap server: poses and perception rasters in, the map's
/// priors out as nav_msgs/OccupancyGrid, rasters uploaded (docs/ros2.md).
#[derive(Debug, Parser)]
#[command(name = "hrmap-ros2", version)]
struct Args {
    /// The HRMap server (http:// or https://).
    #[arg(long, env = "HRMAP_SERVER")]
    server: String,
    /// The map read and written.
    #[arg(long)]
    map: String,
    /// This vehicle's id in its uploads.
    #[arg(long)]
    vehicle_id: String,
    /// A bearer token.
    #[arg(long, env = "HRMAP_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// The CA certificate that signed the server's (PEM file).
    #[arg(long)]
    ca_cert: Option<PathBuf>,
    /// The vehicle's TLS client certificate (PEM file; with --client-key).
    #[arg(long, requires = "client_key")]
    client_cert: Option<PathBuf>,
    /// Its private key (PEM file).
    #[arg(long, requires = "client_cert")]
    client_key: Option<PathBuf>,
    /// What the rasters become.
    #[arg(long, value_enum, default_value = "compact-vote")]
    upload_strategy: Strategy,
    /// Metres driven between compact uploads.
    #[arg(long, default_value_t = 200.0)]
    compact_every_m: f64,
    /// Milliseconds a read waits for its refresh before answering from the cached tiles.
    #[arg(long, default_value_t = 50)]
    refresh_timeout_ms: u32,
    /// Start even while the server is unreachable (connect on first use).
    #[arg(long)]
    lazy: bool,
    /// The DDS domain.
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    domain_id: u16,
    /// The node's name.
    #[arg(long, default_value = "hrmap_bridge")]
    node_name: String,
    /// The pose topic.
    #[arg(long, default_value = "/hrmap/pose")]
    pose_topic: String,
    /// The pose topic's message type.
    #[arg(long, value_enum, default_value = "pose-stamped")]
    pose_type: PoseArg,
    /// The perception raster topic (sensor_msgs/Image, 8UC3 or mono8 of 0/1).
    #[arg(long, default_value = "/hrmap/perception")]
    raster_topic: String,
    /// The grids are published on PREFIX/divider, PREFIX/ped_crossing, PREFIX/boundary.
    #[arg(long, default_value = "/hrmap/prior")]
    prior_prefix: String,
    /// The map version topic (std_msgs/UInt64).
    #[arg(long, default_value = "/hrmap/map_version")]
    version_topic: String,
    /// The grids' frame (the frame of the poses).
    #[arg(long, default_value = "map")]
    map_frame: String,
    /// A raster is uploaded at the pose nearest its stamp if at most this far, ms.
    #[arg(long, default_value_t = 100)]
    max_pose_gap_ms: u64,
    /// Priors are published at most once per this many ms.
    #[arg(long, default_value_t = 100)]
    min_publish_interval_ms: u64,
    /// On stop, ms to wait for the queued uploads.
    #[arg(long, default_value_t = 10_000)]
    flush_timeout_ms: u64,
}

fn read(path: &Option<PathBuf>, what: &str) -> anyhow::Result<Option<String>> {
    path.as_ref()
        .map(|p| {
            std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{what} {}: {e}", p.display()))
        })
        .transpose()
}

fn config(args: Args) -> anyhow::Result<BridgeConfig> {
    // The C ABI's own readings of these options, so both refuse the same values.
    let refresh_timeout = options::refresh_timeout(args.refresh_timeout_ms)
        .map_err(|f| anyhow::anyhow!("--refresh-timeout-ms: {}", f.message))?;
    let code = match args.upload_strategy {
        Strategy::EveryFrame => HRMAP_UPLOAD_EVERY_FRAME,
        Strategy::CompactVote => HRMAP_UPLOAD_COMPACT_VOTE,
        Strategy::CompactExact => HRMAP_UPLOAD_COMPACT_EXACT,
        Strategy::ReadOnly => HRMAP_UPLOAD_READ_ONLY,
    };
    let strategy = options::strategy(code, args.compact_every_m)
        .map_err(|f| anyhow::anyhow!("--compact-every-m: {}", f.message))?;
    let mut c = BridgeConfig::new(&args.server, &args.map, &args.vehicle_id);
    c.options.token = args.token.clone();
    c.options.ca_cert_pem = read(&args.ca_cert, "--ca-cert")?;
    c.options.identity_pem = match (
        read(&args.client_cert, "--client-cert")?,
        read(&args.client_key, "--client-key")?,
    ) {
        (Some(cert), Some(key)) => Some((cert, key)),
        _ => None,
    };
    c.options.strategy = strategy;
    c.options.refresh_timeout = refresh_timeout;
    c.options.lazy = args.lazy;
    c.domain_id = args.domain_id;
    c.node_name = args.node_name;
    c.pose_topic = args.pose_topic;
    c.pose_type = match args.pose_type {
        PoseArg::PoseStamped => PoseType::PoseStamped,
        PoseArg::Odometry => PoseType::Odometry,
    };
    c.raster_topic = args.raster_topic;
    c.prior_prefix = args.prior_prefix;
    c.version_topic = args.version_topic;
    c.map_frame = args.map_frame;
    c.max_pose_gap = Duration::from_millis(args.max_pose_gap_ms);
    c.min_publish_interval = Duration::from_millis(args.min_publish_interval_ms);
    c.flush_timeout = Duration::from_millis(args.flush_timeout_ms);
    Ok(c)
}

/// Resolves on SIGINT or SIGTERM (watched on a thread of its own).
fn stop_signal() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{signal, SignalKind};
    let (tx, rx) = futures::channel::oneshot::channel::<()>();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()?;
    let (mut int, mut term) = {
        let _entered = runtime.enter();
        (
            signal(SignalKind::interrupt())?,
            signal(SignalKind::terminate())?,
        )
    };
    std::thread::Builder::new()
        .name("hrmap-ros2-signals".into())
        .spawn(move || {
            runtime.block_on(async {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
            });
            let _ = tx.send(());
        })?;
    Ok(async move {
        let _ = rx.await;
    })
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,rustdds=warn,ros2_client=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let config = config(Args::parse())?;
    let stop = stop_signal()?;
    let stats = hrmap_ros2::run(&config, stop)?;
    println!(
        "poses {} published {} uploaded {} dropped {}",
        stats.poses, stats.published, stats.uploaded, stats.dropped
    );
    Ok(())
}
