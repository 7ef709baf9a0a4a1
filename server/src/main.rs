//! `hrmap-server`: parse the settings into the library's [`hrmap_server::Config`], then serve
//! (or print them, or manage tokens); every check is the library's.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "hrmap-server", version, about = "HRMap map service")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The settings of `serve` and `config`: every flag of [`hrmap_server::Config`], and the file
/// under them.
#[derive(clap::Args)]
#[command(after_help = concat!(
    "Every flag can also come from its environment variable (shown as [env: ...]) or from ",
    "the key of the same name in the --config file (max-batch = 512); a flag wins over its ",
    "variable, a variable over the file, the file over the default."
))]
struct Settings {
    /// A TOML file of settings, each key a flag's name without its dashes (`max-batch = 1024`).
    #[arg(long, env = "HRMAP_CONFIG", value_name = "FILE.toml")]
    config: Option<PathBuf>,
    #[command(flatten)]
    server: hrmap_server::Config,
}

#[derive(Subcommand)]
// Parsed once at start: the size of `Serve` costs nothing.
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Serve gRPC and HTTP on the given database.
    Serve(Settings),
    /// Print the effective configuration (flags over environment over file over defaults) as
    /// a --config file, database password redacted, after checking it.
    Config(Settings),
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
        #[arg(long, env = "HRMAP_DB")]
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
        #[arg(long, env = "HRMAP_DB")]
        db: String,
    },
    /// Revoke a token (within 2 s on running servers).
    Revoke {
        /// Database URL.
        #[arg(long, env = "HRMAP_DB")]
        db: String,
        /// Token id.
        #[arg(long)]
        id: i64,
    },
}

/// Fixes glibc's mmap threshold at 128 KiB (unless `MALLOC_MMAP_THRESHOLD_` sets it): by default
/// glibc raises the threshold to the largest block freed (a compression context of about 1 MiB
/// is enough), after which tile planes (192 KiB) come from its per-thread arenas and stay
/// resident once freed. Fixed, every plane is its own mapping, returned when the tile is
/// dropped: a server bounded to 256 MiB of tiles held 339 MiB instead of 1,037 MiB
/// (docs/operations.md, "Bounded memory").
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
fn fix_mmap_threshold() {
    if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_none() {
        // SAFETY: mallopt sets one of the allocator's parameters under its own lock; it takes
        // no pointers.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 128 << 10);
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn fix_mmap_threshold() {}

fn main() -> std::process::ExitCode {
    fix_mmap_threshold();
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
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let sub = matches
        .subcommand()
        .map(|(_, m)| m)
        .context("a subcommand")?;
    match cli.command {
        Command::Token { command } => token(command).await,
        Command::Healthcheck { url, timeout_s } => {
            let timeout = Duration::try_from_secs_f64(timeout_s)
                .ok()
                .filter(|t| !t.is_zero())
                .context("--timeout-s must be a positive number of seconds")?;
            let body = hrmap_server::healthcheck::check(&url, timeout).await?;
            println!("{body}");
            Ok(())
        }
        Command::Config(settings) => {
            let config =
                hrmap_server::config::load(settings.server, sub, settings.config.as_deref())?;
            config.check_static()?;
            print!("{}", config.to_toml());
            Ok(())
        }
        Command::Serve(settings) => {
            let config =
                hrmap_server::config::load(settings.server, sub, settings.config.as_deref())?;
            hrmap_server::serve(config, shutdown_signal(), |addrs| {
                // One line on stdout for scripts and tests that bind port 0.
                println!("hrmap-server ready grpc={} http={}", addrs.grpc, addrs.http);
            })
            .await
            .context("hrmap-server failed")
        }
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
