//! `hrmap_options`: what `hrmap_connect_with` takes beyond the URL (TLS client certificate,
//! upload strategy, refresh deadline, lazy connection), and its defaults.

use std::ffi::{c_char, c_int};
use std::time::Duration;

use ::hrmap_client::upload::{CompactConfig, Fusion, UploadStrategy};

use crate::codes::*;
use crate::ffi::{guard, optional_str, Failure};

/// How long a refresh of the tiles around a pose may take before `hrmap_local_map` answers
/// from the cache (`HRMAP_STALE`), by default: the Rust drive loop's
/// (`DriveConfig::refresh_timeout`).
const DEFAULT_REFRESH_TIMEOUT_MS: u32 = 50;

/// One upload per `hrmap_upload_raster` call, under its id (the default).
pub const HRMAP_UPLOAD_EVERY_FRAME: c_int = 0;
/// Frames fused into compact uploads by vote, every `compact_every_m` driven (the Rust
/// library's default, the best measured map with the `evidence` policy).
pub const HRMAP_UPLOAD_COMPACT_VOTE: c_int = 1;
/// Frames fused into compact uploads exactly (as if each was uploaded).
pub const HRMAP_UPLOAD_COMPACT_EXACT: c_int = 2;
/// Nothing uploaded: `hrmap_upload_raster` checks its arguments and queues nothing.
pub const HRMAP_UPLOAD_READ_ONLY: c_int = 3;

/// Options of `hrmap_connect_with`; fill with `hrmap_options_init`, then set what differs.
/// Every string may be NULL (none) and is read during the call only.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
#[allow(non_camel_case_types)]
pub struct hrmap_options {
    /// Bearer token (servers with `--auth token`).
    pub token: *const c_char,
    /// PEM of the CA certificate that signed the server's (`https://` URLs).
    pub ca_cert_pem: *const c_char,
    /// PEM certificate chain this vehicle presents (servers with `--auth mtls`); with
    /// `client_key_pem`, both or neither.
    pub client_cert_pem: *const c_char,
    /// PEM private key of `client_cert_pem`.
    pub client_key_pem: *const c_char,
    /// One of the `HRMAP_UPLOAD_*` strategies.
    pub upload_strategy: c_int,
    /// Distance driven between compact uploads, metres, in [1, 10000] (compact strategies).
    pub compact_every_m: f64,
    /// How long `hrmap_local_map` waits for its refresh, ms (>= 1).
    pub refresh_timeout_ms: u32,
    /// Nonzero: connect on first use (the client is made even while the server is down;
    /// reads return `HRMAP_ERR_CONNECT` and uploads wait in the queue until it answers).
    pub lazy: c_int,
}

/// Fills `*options` with the defaults: no token or certificates, every-frame uploads, compact
/// uploads (when chosen) every 200 m, a 50 ms refresh deadline, connecting now.
///
/// # Safety
/// `options` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn hrmap_options_init(options: *mut hrmap_options) -> c_int {
    guard(|| {
        if options.is_null() {
            return Err(Failure::null("options"));
        }
        let defaults = hrmap_options {
            token: std::ptr::null(),
            ca_cert_pem: std::ptr::null(),
            client_cert_pem: std::ptr::null(),
            client_key_pem: std::ptr::null(),
            upload_strategy: HRMAP_UPLOAD_EVERY_FRAME,
            compact_every_m: CompactConfig::default().every_m,
            refresh_timeout_ms: DEFAULT_REFRESH_TIMEOUT_MS,
            lazy: 0,
        };
        // SAFETY: not NULL, and writable by the contract.
        unsafe { *options = defaults };
        Ok(HRMAP_OK)
    })
}

/// The options read into Rust values (what a Rust caller of the same client, the ROS 2 bridge,
/// passes to [`hrmap_client::connect`](crate::client::hrmap_client::connect)).
#[derive(Debug, Clone)]
pub struct Options {
    /// A bearer token, or none.
    pub token: Option<String>,
    /// The CA certificate that signed the server's (PEM), or none: the system's roots.
    pub ca_cert_pem: Option<String>,
    /// The vehicle's TLS client certificate and key (PEM), for a server with `--auth mtls`.
    pub identity_pem: Option<(String, String)>,
    /// What uploads send.
    pub strategy: UploadStrategy,
    /// How long a read waits for its refresh before answering from the cached tiles.
    pub refresh_timeout: Duration,
    /// Connect on first use instead of now.
    pub lazy: bool,
}

impl Options {
    /// `hrmap_connect`'s: a token and a CA certificate, the rest the defaults (every frame
    /// uploaded, a 50 ms refresh deadline, connected now).
    pub fn basic(token: Option<&str>, ca: Option<&str>) -> Self {
        Self {
            token: token.map(str::to_owned),
            ca_cert_pem: ca.map(str::to_owned),
            identity_pem: None,
            strategy: UploadStrategy::EveryFrame,
            refresh_timeout: Duration::from_millis(u64::from(DEFAULT_REFRESH_TIMEOUT_MS)),
            lazy: false,
        }
    }

    /// Reads and checks `o`.
    ///
    /// # Safety
    /// The strings of `o` are NULL or NUL-terminated and valid for the call.
    pub(crate) unsafe fn read(o: &hrmap_options) -> Result<Self, Failure> {
        // SAFETY: the caller's contract.
        let (token, ca, cert, key) = unsafe {
            (
                optional_str(o.token, "token")?,
                optional_str(o.ca_cert_pem, "ca_cert_pem")?,
                optional_str(o.client_cert_pem, "client_cert_pem")?,
                optional_str(o.client_key_pem, "client_key_pem")?,
            )
        };
        let identity_pem = match (cert, key) {
            (Some(c), Some(k)) => Some((c.to_owned(), k.to_owned())),
            (None, None) => None,
            _ => {
                return Err(Failure::invalid(
                    "client_cert_pem and client_key_pem: give both or neither",
                ))
            }
        };
        let strategy = strategy(o.upload_strategy, o.compact_every_m)?;
        let refresh_timeout = refresh_timeout(o.refresh_timeout_ms)?;
        Ok(Self {
            token: token.map(str::to_owned),
            ca_cert_pem: ca.map(str::to_owned),
            identity_pem,
            strategy,
            refresh_timeout,
            lazy: o.lazy != 0,
        })
    }
}

/// The upload strategy `code` (one of the `HRMAP_UPLOAD_*` values), compact ones every
/// `every_m` metres driven ([1, 10,000]): `hrmap_options::upload_strategy` and
/// `compact_every_m`, and the ROS 2 bridge's `--upload-strategy` and `--compact-every-m`.
pub fn strategy(code: c_int, every_m: f64) -> Result<UploadStrategy, Failure> {
    let compact = |fusion| {
        let config = CompactConfig {
            every_m,
            fusion,
            ..CompactConfig::default()
        };
        config
            .validate()
            .map(|()| UploadStrategy::Compact(config))
            .map_err(|e| Failure::invalid(e.to_string()))
    };
    match code {
        HRMAP_UPLOAD_EVERY_FRAME => Ok(UploadStrategy::EveryFrame),
        HRMAP_UPLOAD_COMPACT_VOTE => compact(Fusion::default()),
        HRMAP_UPLOAD_COMPACT_EXACT => compact(Fusion::Exact),
        HRMAP_UPLOAD_READ_ONLY => Ok(UploadStrategy::ReadOnly),
        other => Err(Failure::invalid(format!(
            "upload_strategy {other}: not one of the HRMAP_UPLOAD_* values"
        ))),
    }
}

/// A refresh deadline of `ms` milliseconds, at least 1 (`hrmap_options::refresh_timeout_ms`,
/// `hrmap_set_refresh_timeout`, the ROS 2 bridge's `--refresh-timeout-ms`).
pub fn refresh_timeout(ms: u32) -> Result<Duration, Failure> {
    if ms == 0 {
        return Err(Failure::invalid("a refresh timeout of 0 ms"));
    }
    Ok(Duration::from_millis(u64::from(ms)))
}
