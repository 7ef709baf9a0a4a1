//! Every check of a [`Config`], in one place, and what a checked one gives the server: its
//! settings in the types the server runs on (durations, the auth mode, the cluster's settings).

use std::net::SocketAddr;
use std::time::Duration;

use super::{AuthArg, Config};
use crate::auth::AuthMode;
use crate::cluster::ClusterConfig;
use crate::limits::LimitConfig;
use crate::listener::ConnLimits;
use crate::tls::TlsFiles;
use crate::{Result, ServerError};

/// HTTP/2 peers are pinged this often and dropped when they stop answering.
const HTTP2_KEEPALIVE: Duration = Duration::from_secs(20);

/// A [`Config`] that passed [`Config::check`].
#[derive(Debug, Clone)]
pub(crate) struct Checked {
    pub db_url: String,
    pub checkpoint_interval: Duration,
    pub checkpoint_uploads: u64,
    pub checkpoint_max_interval: Duration,
    pub max_message_bytes: usize,
    pub max_batch: usize,
    pub max_queued_uploads: usize,
    pub max_inflight_uploads: usize,
    pub merge_workers: usize,
    pub compact_decode_workers: usize,
    pub compact_upload_log: bool,
    pub disk_reserve_bytes: Option<u64>,
    pub max_maps: usize,
    pub drain_timeout: Duration,
    pub connections: ConnLimits,
    /// `--tile-memory-mb`, or its default for this host.
    pub tile_memory_mb: u64,
    pub cluster: Option<ClusterConfig>,
    pub auth: AuthMode,
    pub limits: LimitConfig,
    pub tls: Option<TlsFiles>,
    pub request_timeout: Duration,
}

fn invalid(message: String) -> ServerError {
    ServerError::Config(message)
}

/// A positive number of seconds, for the flag `--name`.
fn positive_seconds(name: &str, v: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(v)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| {
            invalid(format!(
                "--{name} must be a positive number of seconds, got {v}"
            ))
        })
}

fn at_least_one(name: &str, v: u64) -> Result<()> {
    if v == 0 {
        return Err(invalid(format!("--{name} must be at least 1")));
    }
    Ok(())
}

impl Config {
    /// Checks every setting, with the addresses the server listens on (a non-loopback one
    /// needs `--auth`: protected mode); the first problem found is the error, naming its flag.
    pub(crate) fn check(&self, listeners: &[SocketAddr]) -> Result<Checked> {
        let drain_timeout = Duration::try_from_secs_f64(self.drain_timeout_s).map_err(|_| {
            invalid(format!(
                "--drain-timeout-s must be >= 0, got {}",
                self.drain_timeout_s
            ))
        })?;
        let handshake_timeout = positive_seconds("handshake-timeout-s", self.handshake_timeout_s)?;
        let idle_timeout = positive_seconds("idle-timeout-s", self.idle_timeout_s)?;
        let request_timeout = positive_seconds("request-timeout-s", self.request_timeout_s)?;
        at_least_one(
            "max-streams-per-connection",
            self.max_streams_per_connection.into(),
        )?;
        at_least_one("max-maps", self.max_maps as u64)?;
        at_least_one("max-connections", self.max_connections as u64)?;
        at_least_one("checkpoint-uploads", self.checkpoint_uploads)?;
        let cluster = match (&self.node_id, &self.advertise) {
            (Some(id), Some(advertise)) => {
                crate::cluster::validate_node_id(id)?;
                if self.heartbeat_ms == 0 || self.heartbeat_ms >= self.lease_ms {
                    return Err(invalid(format!(
                        "--heartbeat-ms ({}) must be positive and under --lease-ms ({})",
                        self.heartbeat_ms, self.lease_ms
                    )));
                }
                if self.compact_upload_log {
                    return Err(invalid(
                        "a cluster node does not take --compact-upload-log yet".into(),
                    ));
                }
                let mut c = ClusterConfig::new(id.clone(), advertise.clone());
                c.lease = Duration::from_millis(self.lease_ms);
                c.heartbeat = Duration::from_millis(self.heartbeat_ms);
                Some(c)
            }
            (None, None) => None,
            _ => {
                return Err(invalid(
                    "--node-id and --advertise go together (a cluster node needs both)".into(),
                ))
            }
        };
        let tls = match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => Some(TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
                client_ca: self.client_ca.clone(),
            }),
            (None, None) if self.client_ca.is_none() => None,
            _ => {
                return Err(invalid(
                    "--tls-cert and --tls-key go together (and --client-ca needs them)".into(),
                ))
            }
        };
        let auth = self.auth_mode(listeners)?;
        if auth == AuthMode::Mtls && tls.as_ref().is_none_or(|t| t.client_ca.is_none()) {
            return Err(invalid(
                "--auth mtls needs TLS with client certificates: --tls-cert, --tls-key and \
                 --client-ca"
                    .into(),
            ));
        }
        if tls.as_ref().is_some_and(|t| t.client_ca.is_some()) && auth != AuthMode::Mtls {
            return Err(invalid(
                "--client-ca is for --auth mtls (client certificates are the callers' identity)"
                    .into(),
            ));
        }
        let mut limits = LimitConfig::default();
        match (self.vehicle_rate, self.vehicle_burst) {
            (Some(rate), Some(burst)) => {
                if !(rate > 0.0 && rate.is_finite() && burst >= 1.0 && burst.is_finite()) {
                    return Err(invalid(format!(
                        "--vehicle-rate must be positive and --vehicle-burst at least 1 (got \
                         {rate}, {burst})"
                    )));
                }
                limits.rate = Some((rate, burst));
            }
            (None, None) => {}
            _ => {
                return Err(invalid(
                    "--vehicle-rate and --vehicle-burst go together".into(),
                ))
            }
        }
        if let Some(v) = self.max_speed_mps {
            if !(v > 0.0 && v.is_finite()) {
                return Err(invalid(format!(
                    "--max-speed-mps must be positive, got {v}"
                )));
            }
            limits.max_speed_mps = Some(v);
        }
        let (rate, burst) = (self.vehicle_compact_rate, self.vehicle_compact_burst);
        if !(rate >= 0.0 && rate.is_finite() && burst.is_finite()) {
            return Err(invalid(format!(
                "--vehicle-compact-rate must be 0 (no budget) or positive, and \
                 --vehicle-compact-burst finite (got {rate}, {burst})"
            )));
        }
        if rate > 0.0 {
            let least = hrmap_core::MAX_COMPACT_TILES as f64
                * (hrmap_core::TILE_COST + hrmap_core::TILE_BYTES as u64) as f64;
            if burst < least {
                return Err(invalid(format!(
                    "--vehicle-compact-burst must be at least {least} (the costliest compact \
                     update), got {burst}"
                )));
            }
            limits.compact = Some((rate, burst));
        }
        let server_rate = self.compact_rate_or_default();
        if !(server_rate >= 0.0 && server_rate.is_finite()) {
            return Err(invalid(format!(
                "--compact-rate must be 0 (no server-wide budget) or positive, got {server_rate}"
            )));
        }
        if server_rate > 0.0 {
            let least = hrmap_core::MAX_COMPACT_TILES as f64
                * (hrmap_core::TILE_COST + hrmap_core::TILE_BYTES as u64) as f64;
            limits.server_compact = Some((server_rate, burst.max(least)));
        }
        Ok(Checked {
            db_url: self.db_url.clone(),
            // 0 is taken as 1 ms, and the bounds below as at least 1, as they always were.
            checkpoint_interval: Duration::from_millis(self.checkpoint_interval_ms.max(1)),
            checkpoint_uploads: self.checkpoint_uploads,
            // Checked once per interval: a shorter bound is the interval.
            checkpoint_max_interval: Duration::from_millis(
                self.checkpoint_max_interval_ms
                    .max(self.checkpoint_interval_ms)
                    .max(1),
            ),
            max_message_bytes: self.max_message_bytes,
            max_batch: self.max_batch.max(1),
            max_queued_uploads: self.max_queued_uploads.max(1),
            max_inflight_uploads: self.max_inflight_uploads.max(1),
            merge_workers: self.merge_workers,
            compact_decode_workers: self.compact_decode_workers,
            compact_upload_log: self.compact_upload_log,
            disk_reserve_bytes: self.disk_reserve_mb.map(|mb| mb.saturating_mul(1 << 20)),
            max_maps: self.max_maps,
            drain_timeout,
            connections: ConnLimits {
                handshake_timeout,
                idle_timeout,
                max_connections: self.max_connections,
                http2_keepalive: HTTP2_KEEPALIVE,
                max_streams_per_connection: self.max_streams_per_connection,
            },
            tile_memory_mb: self.tile_memory_mb_or_default(),
            cluster,
            auth,
            limits,
            tls,
            request_timeout,
        })
    }

    /// `--compact-rate`, or, unset, [`crate::limits::COMPACT_RATE_PER_CORE`] per core of
    /// this host.
    pub fn compact_rate_or_default(&self) -> f64 {
        self.compact_rate.unwrap_or_else(|| {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            crate::limits::COMPACT_RATE_PER_CORE * cores as f64
        })
    }

    /// `--tile-memory-mb`, or, unset, the bound this host derives
    /// ([`crate::host_memory::default_tile_memory_mb`]).
    pub fn tile_memory_mb_or_default(&self) -> u64 {
        self.tile_memory_mb
            .unwrap_or_else(crate::host_memory::default_tile_memory_mb)
    }

    /// Every check [`crate::serve`] makes before it opens anything, on the configured
    /// addresses (`hrmap-server config` runs them).
    pub fn check_static(&self) -> Result<()> {
        self.check(&[self.grpc, self.http]).map(|_| ())
    }

    /// The auth mode: `--auth` when given; without it, off on loopback listeners and a
    /// refusal otherwise (protected mode). `--auth off` on a public address starts with a
    /// warning.
    fn auth_mode(&self, listeners: &[SocketAddr]) -> Result<AuthMode> {
        let public: Vec<String> = listeners
            .iter()
            .filter(|a| !a.ip().is_loopback())
            .map(ToString::to_string)
            .collect();
        match self.auth {
            Some(AuthArg::Tokens) => Ok(AuthMode::Tokens),
            Some(AuthArg::Mtls) => Ok(AuthMode::Mtls),
            Some(AuthArg::Off) => {
                if !public.is_empty() {
                    tracing::warn!(listeners = ?public, "--auth off on a non-loopback address: anyone who reaches it can create maps and upload");
                }
                Ok(AuthMode::Off)
            }
            None if public.is_empty() => Ok(AuthMode::Off),
            None => Err(invalid(format!(
                "refusing to serve {} without authentication (protected mode): pass --auth \
                 tokens (create tokens with `hrmap-server token create --db URL --role ...`), \
                 or --auth off to serve anyone who reaches the address, or listen on loopback",
                public.join(" and ")
            ))),
        }
    }
}
