//! `hrmap-server`: parse options, bind the listeners, run the service until SIGINT/SIGTERM.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "hrmap-server", version, about = "HRMap map service")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
// Parsed once at start: the size of `Serve` costs nothing.
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Serve gRPC and HTTP on the given database.
    Serve {
        /// Database URL: `sqlite://PATH` (the file is created if missing) or
        /// `postgres://USER@HOST:PORT/DB` (the database must exist; the schema is created).
        #[arg(long, default_value = "sqlite://hrmap.db")]
        db: String,
        /// gRPC listen address (port 0 picks a free port).
        #[arg(long, default_value = "127.0.0.1:50051")]
        grpc: SocketAddr,
        /// HTTP listen address (health, metrics, tile pictures).
        #[arg(long, default_value = "127.0.0.1:8080")]
        http: SocketAddr,
        /// Milliseconds between checkpoints of changed tiles.
        #[arg(long, default_value_t = 1000)]
        checkpoint_interval_ms: u64,
        /// Largest gRPC request accepted, bytes.
        #[arg(long, default_value_t = 1 << 20)]
        max_message_bytes: usize,
        /// Most uploads per group commit.
        #[arg(long, default_value_t = 512)]
        max_batch: usize,
        /// Most uploads waiting to be committed; beyond, uploads are refused at once
        /// (RESOURCE_EXHAUSTED with retry-after-ms) instead of queueing without bound.
        #[arg(long, default_value_t = 2048)]
        max_queued_uploads: usize,
        /// Most uploads handled at once; beyond, uploads are refused before decoding
        /// (RESOURCE_EXHAUSTED with retry-after-ms).
        #[arg(long, default_value_t = 512)]
        max_inflight_uploads: usize,
        /// Empty stored rasters of uploads once a checkpoint covers them (keeps ids for
        /// idempotency; the log can then no longer rebuild the map under another policy).
        #[arg(long)]
        compact_upload_log: bool,
        /// Seconds a shutdown (SIGTERM/SIGINT) waits for requests in flight before it closes
        /// every connection.
        #[arg(long, default_value_t = 10.0)]
        drain_timeout_s: f64,
        /// Refuse uploads (RESOURCE_EXHAUSTED) while the database's file system has fewer than
        /// this many MiB free [default: 64, or 5 % of the file system when that is less].
        #[arg(long)]
        disk_reserve_mb: Option<u64>,
        /// Most maps the server holds; CreateMap beyond is RESOURCE_EXHAUSTED.
        #[arg(long, default_value_t = 10_000)]
        max_maps: usize,
        /// Most MiB of decoded tiles held in memory (192 KiB a tile; at least 16 tiles): least
        /// recently used tiles beyond it are written if changed, dropped, and loaded again
        /// when needed [default: no bound].
        #[arg(long)]
        tile_memory_mb: Option<u64>,
        /// Seconds a new connection has to bring its first complete request.
        #[arg(long, default_value_t = 10.0)]
        handshake_timeout_s: f64,
        /// Seconds a connection may stay open with no request in flight.
        #[arg(long, default_value_t = 120.0)]
        idle_timeout_s: f64,
        /// Most connections open at once on each listener.
        #[arg(long, default_value_t = 10_000)]
        max_connections: usize,
        /// Run as a node of a cluster on one PostgreSQL database, under this id (unique among
        /// the nodes; letters, digits, '.', '_', '-'). Needs --advertise.
        #[arg(long, requires = "advertise")]
        node_id: Option<String>,
        /// The gRPC address other nodes and clients reach this node at (HOST:PORT), listed by
        /// GET /cluster.
        #[arg(long, requires = "node_id")]
        advertise: Option<String>,
        /// Cluster: milliseconds a partition lease lasts after its last renewal; a node that
        /// stops renewing loses its partitions after this.
        #[arg(long, default_value_t = 3000)]
        lease_ms: u64,
        /// Cluster: milliseconds between heartbeats (each renews the leases); under the lease.
        #[arg(long, default_value_t = 1000)]
        heartbeat_ms: u64,
        /// Who may call: `tokens` (bearer tokens from `hrmap-server token create`), `mtls`
        /// (client certificates signed by --client-ca: OU the role, CN the vehicle id) or
        /// `off`. Without it a listener on a non-loopback address is refused at start.
        #[arg(long, value_parser = ["off", "tokens", "mtls"])]
        auth: Option<String>,
        /// Uploads per second each vehicle may send (a token bucket per map and vehicle id;
        /// beyond it RESOURCE_EXHAUSTED with retry-after-ms) [default: no limit].
        #[arg(long, requires = "vehicle_burst")]
        vehicle_rate: Option<f64>,
        /// Uploads a vehicle may send at once before --vehicle-rate applies.
        #[arg(long, requires = "vehicle_rate")]
        vehicle_burst: Option<f64>,
        /// Refuse (FAILED_PRECONDITION) an upload whose pose is further from the same
        /// vehicle's latest one than this speed over the elapsed time, plus 5 m
        /// [default: no check].
        #[arg(long)]
        max_speed_mps: Option<f64>,
        /// Serve both listeners over TLS with this certificate chain (PEM, leaf first).
        #[arg(long, requires = "tls_key")]
        tls_cert: Option<std::path::PathBuf>,
        /// The private key of --tls-cert (PEM).
        #[arg(long, requires = "tls_cert")]
        tls_key: Option<std::path::PathBuf>,
        /// CA certificates (PEM) that client certificates must chain to (--auth mtls).
        #[arg(long, requires = "tls_cert")]
        client_ca: Option<std::path::PathBuf>,
        /// Seconds a gRPC call may take before it is answered DEADLINE_EXCEEDED (a client's
        /// shorter grpc-timeout wins).
        #[arg(long, default_value_t = 30.0)]
        request_timeout_s: f64,
        /// Most requests (HTTP/2 streams) open at once on one gRPC connection.
        #[arg(long, default_value_t = 256)]
        max_streams_per_connection: u32,
    },
    /// Manage the access tokens of a database (`--auth tokens`).
    Token {
        #[command(subcommand)]
        command: TokenCommand,
    },
    /// Exit 0 when a server answers 200 on a health URL (for container health checks).
    Healthcheck {
        /// Plain-HTTP URL: `/healthz` (the process serves) or `/readyz` (it takes uploads).
        #[arg(long, default_value = "http://127.0.0.1:8080/readyz")]
        url: String,
        /// Seconds to wait for the answer.
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
    },
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Create a token; the token is the last line of stdout (shown only now: the database
    /// keeps a salted hash).
    Create {
        /// Database URL.
        #[arg(long)]
        db: String,
        /// admin (create maps, read), vehicle (upload as --vehicle-id to --maps, read them) or
        /// reader (read --maps).
        #[arg(long, value_parser = ["admin", "vehicle", "reader"])]
        role: String,
        /// The vehicle id a vehicle token uploads as.
        #[arg(long)]
        vehicle_id: Option<String>,
        /// The maps it may use, comma-separated [default: every map].
        #[arg(long, value_delimiter = ',')]
        maps: Option<Vec<String>>,
        /// Seconds until it expires [default: never].
        #[arg(long)]
        expires_in_s: Option<u64>,
    },
    /// List the tokens (ids, roles, scopes, expiry, revocation; never secrets).
    List {
        /// Database URL.
        #[arg(long)]
        db: String,
    },
    /// Revoke a token (within 2 s on running servers).
    Revoke {
        /// Database URL.
        #[arg(long)]
        db: String,
        /// Token id.
        #[arg(long)]
        id: i64,
    },
}

fn main() -> std::process::ExitCode {
    let result = tokio::runtime::Runtime::new()
        .context("starting the async runtime")
        .and_then(|rt| {
            let result = rt.block_on(serve());
            // The drain is bounded by `serve`; do not wait on stray blocking work after it.
            rt.shutdown_timeout(Duration::from_millis(500));
            result
        });
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn serve() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let command = match Cli::parse().command {
        Command::Token { command } => return token(command).await,
        Command::Healthcheck { url, timeout_s } => {
            let timeout = Duration::try_from_secs_f64(timeout_s)
                .ok()
                .filter(|t| !t.is_zero())
                .context("--timeout-s must be a positive number of seconds")?;
            let body = hrmap_server::healthcheck::check(&url, timeout).await?;
            println!("{body}");
            return Ok(());
        }
        serve => serve,
    };
    let Command::Serve {
        db,
        grpc,
        http,
        checkpoint_interval_ms,
        max_message_bytes,
        max_batch,
        max_queued_uploads,
        max_inflight_uploads,
        compact_upload_log,
        drain_timeout_s,
        disk_reserve_mb,
        max_maps,
        tile_memory_mb,
        handshake_timeout_s,
        idle_timeout_s,
        max_connections,
        node_id,
        advertise,
        lease_ms,
        heartbeat_ms,
        auth,
        vehicle_rate,
        vehicle_burst,
        max_speed_mps,
        tls_cert,
        tls_key,
        client_ca,
        request_timeout_s,
        max_streams_per_connection,
    } = command
    else {
        unreachable!("tokens are handled above")
    };
    let auth = protected_mode(auth.as_deref(), &[grpc, http])?;
    let seconds = |name: &str, v: f64| -> anyhow::Result<Duration> {
        Duration::try_from_secs_f64(v)
            .ok()
            .filter(|d| !d.is_zero())
            .with_context(|| format!("--{name} must be a positive number of seconds, got {v}"))
    };
    let drain_timeout = Duration::try_from_secs_f64(drain_timeout_s)
        .with_context(|| format!("--drain-timeout-s must be >= 0, got {drain_timeout_s}"))?;
    let handshake_timeout = seconds("handshake-timeout-s", handshake_timeout_s)?;
    let idle_timeout = seconds("idle-timeout-s", idle_timeout_s)?;
    let request_timeout = seconds("request-timeout-s", request_timeout_s)?;
    anyhow::ensure!(
        max_streams_per_connection > 0,
        "--max-streams-per-connection must be at least 1"
    );
    anyhow::ensure!(max_maps > 0, "--max-maps must be at least 1");
    anyhow::ensure!(max_connections > 0, "--max-connections must be at least 1");
    let cluster = match (node_id, advertise) {
        (Some(id), Some(advertise)) => {
            hrmap_server::cluster::validate_node_id(&id)?;
            anyhow::ensure!(
                heartbeat_ms > 0 && heartbeat_ms < lease_ms,
                "--heartbeat-ms ({heartbeat_ms}) must be positive and under --lease-ms ({lease_ms})"
            );
            let mut c = hrmap_server::cluster::ClusterConfig::new(id, advertise);
            c.lease = Duration::from_millis(lease_ms);
            c.heartbeat = Duration::from_millis(heartbeat_ms);
            Some(c)
        }
        _ => None,
    };
    // One server per database (the SQLite file's lock is held until the process exits), or
    // cluster nodes only, each id once.
    let _node_lock = match &cluster {
        None => hrmap_server::store::lock_single_node(&db)
            .await
            .context("hrmap-server failed")?,
        Some(c) => {
            hrmap_server::store::check_cluster_node(&db, &c.node_id)
                .await
                .context("hrmap-server failed")?;
            None
        }
    };
    let grpc_listener = tokio::net::TcpListener::bind(grpc)
        .await
        .with_context(|| format!("binding gRPC address {grpc}"))?;
    let http_listener = tokio::net::TcpListener::bind(http)
        .await
        .with_context(|| format!("binding HTTP address {http}"))?;
    let mut config = hrmap_server::Config::new(db);
    config.checkpoint_interval = Duration::from_millis(checkpoint_interval_ms.max(1));
    config.max_message_bytes = max_message_bytes;
    config.max_batch = max_batch;
    config.max_queued_uploads = max_queued_uploads;
    config.max_inflight_uploads = max_inflight_uploads;
    config.compact_upload_log = compact_upload_log;
    config.tile_memory_mb = tile_memory_mb;
    config.drain_timeout = drain_timeout;
    config.disk_reserve_bytes = disk_reserve_mb.map(|mb| mb.saturating_mul(1 << 20));
    config.max_maps = max_maps;
    config.connections.handshake_timeout = handshake_timeout;
    config.connections.idle_timeout = idle_timeout;
    config.connections.max_connections = max_connections;
    config.connections.max_streams_per_connection = max_streams_per_connection;
    config.request_timeout = request_timeout;
    config.tls = match (tls_cert, tls_key) {
        (Some(cert), Some(key)) => Some(hrmap_server::tls::TlsFiles {
            cert,
            key,
            client_ca,
        }),
        _ => None,
    };
    config.cluster = cluster;
    config.auth = auth;
    if let (Some(rate), Some(burst)) = (vehicle_rate, vehicle_burst) {
        anyhow::ensure!(
            rate > 0.0 && rate.is_finite() && burst >= 1.0 && burst.is_finite(),
            "--vehicle-rate must be positive and --vehicle-burst at least 1 (got {rate}, {burst})"
        );
        config.limits.rate = Some((rate, burst));
    }
    if let Some(v) = max_speed_mps {
        anyhow::ensure!(
            v > 0.0 && v.is_finite(),
            "--max-speed-mps must be positive, got {v}"
        );
        config.limits.max_speed_mps = Some(v);
    }
    hrmap_server::run(
        config,
        grpc_listener,
        http_listener,
        shutdown_signal(),
        |addrs| {
            // One line on stdout for scripts and tests that bind port 0.
            println!("hrmap-server ready grpc={} http={}", addrs.grpc, addrs.http);
        },
    )
    .await
    .context("hrmap-server failed")
}

/// The auth mode: `--auth` when given; without it, off on loopback listeners and a refusal
/// otherwise (protected mode). `--auth off` on a public address starts with a warning.
fn protected_mode(
    auth: Option<&str>,
    listeners: &[SocketAddr],
) -> anyhow::Result<hrmap_server::auth::AuthMode> {
    use hrmap_server::auth::AuthMode;
    let public: Vec<String> = listeners
        .iter()
        .filter(|a| !a.ip().is_loopback())
        .map(ToString::to_string)
        .collect();
    match auth {
        Some("tokens") => Ok(AuthMode::Tokens),
        Some("mtls") => Ok(AuthMode::Mtls),
        Some(_) => {
            if !public.is_empty() {
                tracing::warn!(listeners = ?public, "--auth off on a non-loopback address: anyone who reaches it can create maps and upload");
            }
            Ok(AuthMode::Off)
        }
        None if public.is_empty() => Ok(AuthMode::Off),
        None => anyhow::bail!(
            "refusing to serve {} without authentication (protected mode): pass --auth tokens \
             (create tokens with `hrmap-server token create --db URL --role ...`), or --auth \
             off to serve anyone who reaches the address, or listen on loopback",
            public.join(" and ")
        ),
    }
}

/// `hrmap-server token ...`.
async fn token(command: TokenCommand) -> anyhow::Result<()> {
    use hrmap_server::auth::{NewToken, Role};
    let open = |db: String| async move {
        hrmap_server::store::Store::open(&db, None)
            .await
            .with_context(|| format!("opening {db}"))
    };
    match command {
        TokenCommand::Create {
            db,
            role,
            vehicle_id,
            maps,
            expires_in_s,
        } => {
            let expires_at_ns = expires_in_s.map(|s| {
                hrmap_server::auth::now_ns().saturating_add(
                    i64::try_from(s.saturating_mul(1_000_000_000)).unwrap_or(i64::MAX),
                )
            });
            let new = NewToken {
                role: Role::parse(&role)?,
                vehicle_id,
                maps,
                expires_at_ns,
            };
            new.validate()?;
            let store = open(db).await?;
            let (row, token) = store.create_token(&new).await?;
            store.close().await;
            println!(
                "token {} created: role {}{}{}",
                row.id,
                row.role.as_str(),
                row.vehicle_id
                    .as_deref()
                    .map_or(String::new(), |v| format!(", vehicle {v}")),
                row.maps
                    .as_ref()
                    .map_or(", every map".to_owned(), |m| format!(
                        ", maps {}",
                        m.join(",")
                    ))
            );
            println!("{token}");
        }
        TokenCommand::List { db } => {
            let store = open(db).await?;
            let now = hrmap_server::auth::now_ns();
            println!("id\trole\tvehicle\tmaps\tstate");
            for t in store.list_tokens().await? {
                let state = if t.revoked_at_ns.is_some() {
                    "revoked".to_owned()
                } else if t.expires_at_ns.is_some_and(|e| e <= now) {
                    "expired".to_owned()
                } else if let Some(e) = t.expires_at_ns {
                    format!("valid, expires in {} s", (e - now) / 1_000_000_000)
                } else {
                    "valid".to_owned()
                };
                println!(
                    "{}\t{}\t{}\t{}\t{state}",
                    t.id,
                    t.role.as_str(),
                    t.vehicle_id.as_deref().unwrap_or("-"),
                    t.maps.as_ref().map_or("*".to_owned(), |m| m.join(",")),
                );
            }
            store.close().await;
        }
        TokenCommand::Revoke { db, id } => {
            let store = open(db).await?;
            let found = store.revoke_token(id).await?;
            store.close().await;
            anyhow::ensure!(found, "no token {id}");
            println!("token {id} revoked");
        }
    }
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("installing the SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}
