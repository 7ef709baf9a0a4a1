//! The server's settings, each declared once, here: its name (the flag `--NAME`, the
//! environment variable `HRMAP_NAME` and the key `NAME` of a `--config` file), type, default and
//! help. The binary parses into exactly this struct; an embedding program fills it in
//! ([`Config::new`] takes every default). Where a setting comes from: a flag, else its
//! environment variable, else the configuration file, else the default ([`load`]).
//! [`run`](crate::run) and [`serve`](crate::serve) check every setting ([`Config::check`])
//! and take the single-server lock before anything is served, so an embedded server is held to
//! the same rules as the binary.

mod check;
mod file;

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;

pub(crate) use check::Checked;
pub use file::{load, redacted_url};

/// Who may call (`--auth`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AuthArg {
    /// No authentication.
    Off,
    /// Bearer tokens from `hrmap-server token create`.
    Tokens,
    /// Client certificates signed by `--client-ca` (OU the role, CN the vehicle id).
    Mtls,
}

/// Settings of a server (`hrmap-server serve --help` lists them with their environment
/// variables and defaults).
#[derive(Debug, Clone, PartialEq, Parser, serde::Serialize)]
#[command(no_binary_name = true)]
#[serde(rename_all = "kebab-case")]
pub struct Config {
    /// Database URL: `sqlite://PATH` (the file is created if missing) or
    /// `postgres://USER[:PASSWORD]@HOST:PORT/DB` (the database must exist; the schema is
    /// created).
    #[arg(
        long = "db",
        env = "HRMAP_DB",
        value_name = "URL",
        default_value = "sqlite://hrmap.db"
    )]
    #[serde(rename = "db", serialize_with = "file::serialize_url")]
    pub db_url: String,
    /// gRPC listen address (port 0 picks a free port).
    #[arg(long, env = "HRMAP_GRPC", default_value = "127.0.0.1:50051")]
    pub grpc: SocketAddr,
    /// HTTP listen address (health, metrics, viewer, tile pictures).
    #[arg(long, env = "HRMAP_HTTP", default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// Milliseconds between checks whether a checkpoint of changed tiles is due (on a cluster
    /// node, between checkpoints).
    #[arg(long, env = "HRMAP_CHECKPOINT_INTERVAL_MS", default_value_t = 1000)]
    pub checkpoint_interval_ms: u64,
    /// A single server's checkpoint is due once this many uploads merged since the last one
    /// (they are what a restart replays; 1: at every interval that merged any).
    #[arg(long, env = "HRMAP_CHECKPOINT_UPLOADS", default_value_t = 10_000)]
    pub checkpoint_uploads: u64,
    /// ... or once this many milliseconds passed since the last one (at least
    /// `--checkpoint-interval-ms`), whichever comes first.
    #[arg(
        long,
        env = "HRMAP_CHECKPOINT_MAX_INTERVAL_MS",
        default_value_t = 60_000
    )]
    pub checkpoint_max_interval_ms: u64,
    /// Largest gRPC request accepted, bytes.
    #[arg(long, env = "HRMAP_MAX_MESSAGE_BYTES", default_value_t = 1 << 20)]
    pub max_message_bytes: usize,
    /// Most uploads per group commit.
    #[arg(long, env = "HRMAP_MAX_BATCH", default_value_t = 512)]
    pub max_batch: usize,
    /// Most uploads waiting to be committed; beyond, uploads are refused at once
    /// (RESOURCE_EXHAUSTED with retry-after-ms) instead of queueing without bound.
    #[arg(long, env = "HRMAP_MAX_QUEUED_UPLOADS", default_value_t = 2048)]
    pub max_queued_uploads: usize,
    /// Most uploads handled at once (from receipt to acknowledgement); beyond, uploads are
    /// refused before they are decoded (RESOURCE_EXHAUSTED with retry-after-ms).
    #[arg(long, env = "HRMAP_MAX_INFLIGHT_UPLOADS", default_value_t = 512)]
    pub max_inflight_uploads: usize,
    /// Threads merging one batch (0: one per core).
    #[arg(long, env = "HRMAP_MERGE_WORKERS", default_value_t = 0)]
    pub merge_workers: usize,
    /// Empty stored rasters of uploads once a checkpoint covers them (keeps ids for
    /// idempotency; the log can then no longer rebuild the map under another policy).
    #[arg(long, env = "HRMAP_COMPACT_UPLOAD_LOG")]
    pub compact_upload_log: bool,
    /// Seconds a shutdown (SIGTERM/SIGINT) waits for requests in flight before it closes
    /// every connection.
    #[arg(long, env = "HRMAP_DRAIN_TIMEOUT_S", default_value_t = 10.0)]
    pub drain_timeout_s: f64,
    /// Refuse uploads (RESOURCE_EXHAUSTED) while the database's file system has fewer than
    /// this many MiB free [default: 64, or 5 % of the file system when that is less].
    #[arg(long, env = "HRMAP_DISK_RESERVE_MB")]
    pub disk_reserve_mb: Option<u64>,
    /// Most maps the server holds; CreateMap beyond is RESOURCE_EXHAUSTED.
    #[arg(long, env = "HRMAP_MAX_MAPS", default_value_t = 10_000)]
    pub max_maps: usize,
    /// Most MiB of decoded tiles held in memory (192 KiB a tile; at least 16 tiles): least
    /// recently used tiles beyond it are written if changed, dropped, and loaded again when
    /// needed; a cluster node bounds the tiles of the buckets it holds [default: a quarter of
    /// the host's memory, or of the cgroup's limit where lower; at least 64].
    #[arg(long, env = "HRMAP_TILE_MEMORY_MB")]
    pub tile_memory_mb: Option<u64>,
    /// Seconds a new connection has to bring its first complete request.
    #[arg(long, env = "HRMAP_HANDSHAKE_TIMEOUT_S", default_value_t = 10.0)]
    pub handshake_timeout_s: f64,
    /// Seconds a connection may stay open with no request in flight.
    #[arg(long, env = "HRMAP_IDLE_TIMEOUT_S", default_value_t = 120.0)]
    pub idle_timeout_s: f64,
    /// Most connections open at once on each listener.
    #[arg(long, env = "HRMAP_MAX_CONNECTIONS", default_value_t = 10_000)]
    pub max_connections: usize,
    /// Most requests (HTTP/2 streams) open at once on one gRPC connection.
    #[arg(long, env = "HRMAP_MAX_STREAMS_PER_CONNECTION", default_value_t = 256)]
    pub max_streams_per_connection: u32,
    /// Seconds a gRPC call may take before it is answered DEADLINE_EXCEEDED (a client's
    /// shorter grpc-timeout wins).
    #[arg(long, env = "HRMAP_REQUEST_TIMEOUT_S", default_value_t = 30.0)]
    pub request_timeout_s: f64,
    /// Run as a node of a cluster on one PostgreSQL database, under this id (unique among the
    /// nodes; letters, digits, '.', '_', '-'). Needs --advertise.
    #[arg(long, env = "HRMAP_NODE_ID", requires = "advertise")]
    pub node_id: Option<String>,
    /// The gRPC address other nodes and clients reach this node at (HOST:PORT), listed by
    /// GET /cluster.
    #[arg(long, env = "HRMAP_ADVERTISE", requires = "node_id")]
    pub advertise: Option<String>,
    /// Cluster: milliseconds a partition lease lasts after its last renewal; a node that stops
    /// renewing loses its partitions after this.
    #[arg(long, env = "HRMAP_LEASE_MS", default_value_t = 3000)]
    pub lease_ms: u64,
    /// Cluster: milliseconds between heartbeats (each renews the leases); under the lease.
    #[arg(long, env = "HRMAP_HEARTBEAT_MS", default_value_t = 1000)]
    pub heartbeat_ms: u64,
    /// Who may call: `tokens` (bearer tokens from `hrmap-server token create`), `mtls`
    /// (client certificates signed by --client-ca: OU the role, CN the vehicle id) or `off`.
    /// Without it a listener on a non-loopback address is refused at start.
    #[arg(long, env = "HRMAP_AUTH", value_enum)]
    pub auth: Option<AuthArg>,
    /// Uploads per second each vehicle may send (a token bucket per map and vehicle id; beyond
    /// it RESOURCE_EXHAUSTED with retry-after-ms) [default: no limit].
    #[arg(long, env = "HRMAP_VEHICLE_RATE", requires = "vehicle_burst")]
    pub vehicle_rate: Option<f64>,
    /// Uploads a vehicle may send at once before --vehicle-rate applies.
    #[arg(long, env = "HRMAP_VEHICLE_BURST", requires = "vehicle_rate")]
    pub vehicle_burst: Option<f64>,
    /// Refuse (FAILED_PRECONDITION) an upload whose pose is further from the same vehicle's
    /// latest one than this speed over the elapsed time, plus 5 m [default: no check].
    #[arg(long, env = "HRMAP_MAX_SPEED_MPS")]
    pub max_speed_mps: Option<f64>,
    /// Compact-update work each vehicle may spend per second, in cost units (about one coded
    /// pixel each; DESIGN.md "Compact uploads"), a token bucket per map and vehicle id; beyond
    /// it RESOURCE_EXHAUSTED with retry-after-ms. 0: no budget.
    #[arg(long, env = "HRMAP_VEHICLE_COMPACT_RATE", default_value_t = 200_000.0)]
    pub vehicle_compact_rate: f64,
    /// Cost units a vehicle may spend at once before --vehicle-compact-rate applies (the
    /// bucket's size, at least the costliest compact update, 16 whole tiles: 3,147,776).
    #[arg(
        long,
        env = "HRMAP_VEHICLE_COMPACT_BURST",
        default_value_t = 3_200_000.0
    )]
    pub vehicle_compact_burst: f64,
    /// Compact-update work the whole server accepts per second, in cost units, all vehicles
    /// together: a token bucket holding --vehicle-compact-burst; beyond it RESOURCE_EXHAUSTED
    /// with retry-after-ms. It bounds what callers under many vehicle ids, each within its own
    /// budget, take together. 0: none [default: 2,000,000 a second per core].
    #[arg(long, env = "HRMAP_COMPACT_RATE", allow_negative_numbers = true)]
    pub compact_rate: Option<f64>,
    /// Threads that decode compact updates, off the async runtime (the costly uploads wait
    /// for them among themselves; past 64 waiting per thread, RESOURCE_EXHAUSTED). 0: half the
    /// cores, at least 1.
    #[arg(long, env = "HRMAP_COMPACT_DECODE_WORKERS", default_value_t = 0)]
    pub compact_decode_workers: usize,
    /// Serve both listeners over TLS with this certificate chain (PEM, leaf first).
    #[arg(long, env = "HRMAP_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM).
    #[arg(long, env = "HRMAP_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// CA certificates (PEM) that client certificates must chain to (--auth mtls).
    #[arg(long, env = "HRMAP_CLIENT_CA", requires = "tls_cert")]
    pub client_ca: Option<PathBuf>,
}

impl Config {
    /// Every default, with the given database URL (no flag, variable or file is read).
    pub fn new(db_url: impl Into<String>) -> Self {
        let mut config = Self::defaults();
        config.db_url = db_url.into();
        config
    }

    /// The declared defaults: what the arguments' parser gives for no arguments, with the
    /// environment not consulted.
    fn defaults() -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let command = Self::command().mut_args(|a| a.env(None));
        let matches = command
            .try_get_matches_from(std::iter::empty::<&str>())
            .expect("the defaults parse");
        Self::from_arg_matches(&matches).expect("the defaults convert")
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// DESIGN.md "Server settings": each setting's variable is `HRMAP_` and its flag's name in
    /// capitals, `-` as `_`, and every setting has a default, a help and a variable.
    #[test]
    fn every_setting_has_its_variable_by_name_and_a_help() {
        let command = super::Config::command();
        let args: Vec<_> = command.get_arguments().collect();
        assert!(args.len() >= 29, "{} settings", args.len());
        for arg in args {
            let long = arg.get_long().expect("a long flag");
            let env = arg.get_env().expect("a variable").to_str().unwrap();
            assert_eq!(
                env,
                format!("HRMAP_{}", long.to_uppercase().replace('-', "_"))
            );
            assert!(arg.get_help().is_some(), "--{long} has no help");
        }
    }
}
