//! The client handle and its calls: connect, free, the priors at a pose, queued raster
//! uploads, flush.

use std::ffi::{c_char, c_int};
use std::sync::Mutex;
use std::time::Duration;

use ::hrmap_client::cache::{CacheConfig, TileCache};
use ::hrmap_client::upload::{UploadQueue, UploadQueueConfig, UploadStats};
use ::hrmap_client::MapConnection;
use hrmap_core::{
    footprint_tiles, LocalRaster, Policy, Pose2, Priors, CHANNELS, LOCAL_COLS, LOCAL_ROWS,
    QUERY_CELLS,
};

use crate::codes::*;
use crate::ffi::{guard, optional_str, required_str, warn, Failure};
use crate::options::{hrmap_options, Options};
use crate::uploads::Uploads;

/// Floats of `hrmap_local_map`'s `local_map` buffer: `[3, 200, 100]`.
pub const HRMAP_LOCAL_MAP_LEN: usize = 60_000;
/// Elements of its `prior_pos` and `prior_mask` buffers (and a third of `prior_label`'s):
/// the model contract's K.
pub const HRMAP_PRIOR_CELLS: usize = 5_000;
/// Bytes of `hrmap_upload_raster`'s `raster`: `[3, 200, 100]` of 0/1.
pub const HRMAP_RASTER_LEN: usize = 60_000;
const _: () = assert!(
    HRMAP_LOCAL_MAP_LEN == CHANNELS * LOCAL_ROWS * LOCAL_COLS
        && HRMAP_RASTER_LEN == HRMAP_LOCAL_MAP_LEN
        && HRMAP_PRIOR_CELLS == QUERY_CELLS
);

/// A connection to one HRMap server with its tile cache and upload queue. Opaque to C: made
/// by `hrmap_connect`, used through the functions below, freed by `hrmap_client_free`. Safe to
/// share between threads (calls serialize on the cache and on the queue).
#[allow(non_camel_case_types)]
pub struct hrmap_client {
    /// Runs the upload queue's sender in the background (one worker thread).
    runtime: tokio::runtime::Runtime,
    reads: Mutex<Reads>,
    uploads: Uploads,
}

/// What reading the map needs: a runtime on the calling thread (a read drives its own round
/// trip, with no hop to another thread: that hop cost a fifth of a cache-hit read), its
/// connection, the cache and the priors' buffers.
pub(crate) struct Reads {
    runtime: tokio::runtime::Runtime,
    conn: MapConnection,
    pub(crate) cache: TileCache,
    priors: Priors,
    refresh_timeout: Duration,
}

impl Reads {
    /// The policy of `map`, read from the server (one round trip) the first time.
    pub(crate) fn policy(&mut self, map: &str) -> Result<Policy, Failure> {
        if let Ok(p) = self.cache.policy(map) {
            return Ok(p);
        }
        let info = self.runtime.block_on(self.conn.get_map(map))?;
        self.cache.add_map(map, info.policy);
        Ok(info.policy)
    }

    /// Makes `map` known to the cache (its policy read from the server) and refreshes the
    /// tiles around `pose`: [`HRMAP_OK`], or [`HRMAP_STALE`] when the refresh failed or timed
    /// out (the reason kept as the thread's message).
    fn refresh(&mut self, map: &str, pose: &Pose2) -> Result<i32, Failure> {
        self.policy(map)?;
        let Reads {
            runtime,
            conn,
            cache,
            refresh_timeout,
            ..
        } = self;
        let timeout = *refresh_timeout;
        let refresh = runtime.block_on(async {
            tokio::time::timeout(timeout, cache.refresh(conn, map, pose)).await
        });
        match refresh {
            Ok(Ok(_)) => Ok(HRMAP_OK),
            Ok(Err(e)) => {
                warn(&format!(
                    "priors from the cached tiles: the refresh failed: {e}"
                ));
                Ok(HRMAP_STALE)
            }
            Err(_) => {
                warn(&format!(
                    "priors from the cached tiles: no refresh within {timeout:?}"
                ));
                Ok(HRMAP_STALE)
            }
        }
    }
}

impl hrmap_client {
    /// Connects to the server at `url` with `options`: what `hrmap_connect_with` does (and
    /// `hrmap_connect` with its two options), and how Rust callers (the ROS 2 bridge) connect.
    pub fn connect(url: &str, options: Options) -> Result<Self, Failure> {
        crate::ffi::ignore_sigpipe();
        let no_runtime = |e: std::io::Error| {
            Failure::new(HRMAP_ERR_INTERNAL, format!("cannot start a runtime: {e}"))
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("hrmap-c-uploads")
            .enable_all()
            .build()
            .map_err(no_runtime)?;
        let reads_runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(no_runtime)?;
        let builder = || {
            let mut b = MapConnection::builder(url);
            if let Some(t) = &options.token {
                b = b.token(t.clone());
            }
            if let Some(pem) = &options.ca_cert_pem {
                b = b.ca_cert_pem(pem.as_bytes().to_vec());
            }
            if let Some((cert, key)) = &options.identity_pem {
                b = b.client_identity_pem(cert.as_bytes().to_vec(), key.as_bytes().to_vec());
            }
            b
        };
        // A lazy connection fails only on what the caller passed (a malformed URL, certificates
        // that do not parse): the uploads' one, made on first use. The reads' one is eager unless
        // asked otherwise: it says whether the server answers.
        let lazy = |rt: &tokio::runtime::Runtime| {
            let _entered = rt.enter();
            builder()
                .lazy()
                .map_err(|e| Failure::invalid(e.to_string()))
        };
        let upload_conn = lazy(&runtime)?;
        let conn = if options.lazy {
            lazy(&reads_runtime)?
        } else {
            reads_runtime.block_on(builder().connect())?
        };
        let queue = {
            let _entered = runtime.enter();
            UploadQueue::spawn(upload_conn, UploadQueueConfig::default())?
        };
        let cache = TileCache::new(CacheConfig::default())?;
        let priors = Priors::new(QUERY_CELLS).map_err(::hrmap_client::ClientError::from)?;
        Ok(hrmap_client {
            runtime,
            reads: Mutex::new(Reads {
                runtime: reads_runtime,
                conn,
                cache,
                priors,
                refresh_timeout: options.refresh_timeout,
            }),
            uploads: Uploads::new(queue, options.strategy),
        })
    }

    /// The priors at `pose` in `map`, refreshed as `hrmap_local_map` refreshes them, handed to
    /// `read`: [`HRMAP_OK`] or [`HRMAP_STALE`] (the refresh failed or timed out; the cached
    /// tiles were used) with what `read` returned.
    pub fn read_priors<R>(
        &self,
        map: &str,
        pose: &Pose2,
        read: impl FnOnce(&Priors) -> R,
    ) -> Result<(i32, R), Failure> {
        let mut reads = self.reads.lock().unwrap_or_else(|p| p.into_inner());
        let code = reads.refresh(map, pose)?;
        let Reads { cache, priors, .. } = &mut *reads;
        cache.priors_into(map, pose, priors)?;
        Ok((code, read(priors)))
    }

    /// The map version the priors at `pose` were read at: the newest version among the cached
    /// tiles their window reaches (0 when none holds anything yet). It changes when, and only
    /// when, one of those tiles did.
    pub fn map_version(&self, map: &str, pose: &Pose2) -> u64 {
        let reads = self.reads.lock().unwrap_or_else(|p| p.into_inner());
        footprint_tiles(pose)
            .into_iter()
            .map(|k| reads.cache.version(map, k))
            .max()
            .unwrap_or(0)
    }

    /// Queues one frame's raster under the client's strategy: what `hrmap_upload_raster` does
    /// once its arguments are read.
    #[allow(clippy::too_many_arguments)] // the C call's arguments
    pub fn upload_frame(
        &self,
        map: &str,
        vehicle_id: &str,
        upload_id: &str,
        timestamp_ns: i64,
        pose: Pose2,
        raster: &LocalRaster,
    ) -> Result<i32, Failure> {
        self.uploads.frame(
            &self.reads,
            map,
            vehicle_id,
            upload_id,
            timestamp_ns,
            pose,
            raster,
        )
    }

    /// Queues what compact strategies have fused, then waits until every queued upload is
    /// acknowledged ([`HRMAP_OK`]) or `timeout` passed ([`HRMAP_ERR_TIMEOUT`]).
    pub fn flush(&self, timeout: Duration) -> Result<i32, Failure> {
        self.uploads.send_all_fused(&self.reads)?;
        if self.runtime.block_on(self.uploads.queue.flush(timeout)) {
            return Ok(HRMAP_OK);
        }
        let why = self
            .uploads
            .queue
            .last_error()
            .map(|e| format!(": the last attempt failed: {e}"))
            .unwrap_or_default();
        Err(Failure::new(
            HRMAP_ERR_TIMEOUT,
            format!(
                "uploads still unacknowledged after {} ms{why}",
                timeout.as_millis()
            ),
        ))
    }

    /// The upload queue's counters.
    pub fn upload_stats(&self) -> UploadStats {
        self.uploads.queue.stats()
    }
}

/// Connects to the server at `url` (`http://` or `https://`), now: fails with
/// `HRMAP_ERR_CONNECT` when it cannot be reached. `token` (a bearer token) and `ca_cert_pem`
/// (the CA certificate that signed the server's, PEM) may be NULL. On success `*out` holds a
/// client that is the caller's until `hrmap_client_free`; on failure `*out` is set to NULL.
///
/// # Safety
/// `url`, `token` and `ca_cert_pem` are NULL or NUL-terminated strings; `out` is NULL or
/// points to writable storage for one pointer.
#[no_mangle]
pub unsafe extern "C" fn hrmap_connect(
    url: *const c_char,
    token: *const c_char,
    ca_cert_pem: *const c_char,
    out: *mut *mut hrmap_client,
) -> c_int {
    let make = || {
        // SAFETY: the strings by the contract above.
        let (url, token, ca) = unsafe {
            (
                required_str(url, "url")?,
                optional_str(token, "token")?,
                optional_str(ca_cert_pem, "ca_cert_pem")?,
            )
        };
        hrmap_client::connect(url, Options::basic(token, ca))
    };
    // SAFETY: `out` by the contract above.
    unsafe { connect_into(out, make) }
}

/// Runs `make` and hands its client to the caller through `out` (NULL there on failure).
///
/// # Safety
/// `out` is NULL or writable storage for one pointer.
unsafe fn connect_into(
    out: *mut *mut hrmap_client,
    make: impl FnOnce() -> Result<hrmap_client, Failure>,
) -> c_int {
    guard(|| {
        if out.is_null() {
            return Err(Failure::null("out"));
        }
        // SAFETY: not NULL, and writable by the contract.
        unsafe { *out = std::ptr::null_mut() };
        let client = make()?;
        // SAFETY: as above.
        unsafe { *out = Box::into_raw(Box::new(client)) };
        Ok(HRMAP_OK)
    })
}

/// `hrmap_connect` with options (`hrmap_options_init` fills the defaults): a TLS client
/// certificate, the upload strategy, the refresh deadline, connecting on first use. `options`
/// may be NULL (the defaults). On success `*out` holds a client that is the caller's until
/// `hrmap_client_free`; on failure `*out` is set to NULL.
///
/// # Safety
/// `url` is NULL or a NUL-terminated string; `options` NULL or pointing to options whose
/// strings are NULL or NUL-terminated; `out` NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn hrmap_connect_with(
    url: *const c_char,
    options: *const hrmap_options,
    out: *mut *mut hrmap_client,
) -> c_int {
    let make = || {
        // SAFETY: the string by the contract above.
        let url = unsafe { required_str(url, "url") }?;
        // SAFETY: NULL or valid options whose strings are valid, by the contract.
        let options = match unsafe { options.as_ref() } {
            // SAFETY: as above.
            Some(o) => unsafe { Options::read(o) }?,
            None => Options::basic(None, None),
        };
        hrmap_client::connect(url, options)
    };
    // SAFETY: `out` by the contract above.
    unsafe { connect_into(out, make) }
}

/// Frees a client made by `hrmap_connect`: uploads not yet acknowledged are given up (call
/// `hrmap_flush` first to wait for them). NULL is a no-op.
///
/// # Safety
/// `client` is NULL or a client from `hrmap_connect` not yet freed, that no other thread is
/// using.
#[no_mangle]
pub unsafe extern "C" fn hrmap_client_free(client: *mut hrmap_client) {
    if client.is_null() {
        return;
    }
    let _ = guard(|| {
        // SAFETY: made by Box::into_raw in hrmap_connect and not freed, by the contract.
        let client = unsafe { Box::from_raw(client) };
        let hrmap_client {
            runtime, uploads, ..
        } = *client;
        drop(uploads);
        runtime.shutdown_timeout(Duration::from_millis(100));
        Ok(HRMAP_OK)
    });
}

/// The priors of the model contract at the pose `(x_m, y_m, yaw_rad)` of the ego in map
/// `map`'s frame, as the Rust API gives them: the tiles around the pose are refreshed (one
/// round trip, only changed tiles travel; at most 50 ms unless `hrmap_set_refresh_timeout`
/// said otherwise, else the cached tiles are used and `HRMAP_STALE` returned), then written
/// into the caller's buffers:
/// - `local_map`: `HRMAP_LOCAL_MAP_LEN` floats, `[3, 200, 100]`, 1.0 where the map's value is
///   above its `S_th`, else 0.0;
/// - `prior_pos`: `HRMAP_PRIOR_CELLS` cell indices `r * 50 + c`, -1 in the padding;
/// - `prior_label`: `HRMAP_PRIOR_CELLS * 3` floats, each kept cell's channels (0 or 1);
/// - `prior_mask`: `HRMAP_PRIOR_CELLS` bytes, 1 for kept cells, 0 for the padding.
///
/// The first call for a map reads its policy from the server (`HRMAP_ERR_NOT_FOUND` when it
/// does not exist). Nothing is written on failure.
///
/// # Safety
/// `client` is a live client; `map` a NUL-terminated string; each buffer NULL or valid for
/// writing its length.
#[no_mangle]
pub unsafe extern "C" fn hrmap_local_map(
    client: *mut hrmap_client,
    map: *const c_char,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    local_map: *mut f32,
    prior_pos: *mut i64,
    prior_label: *mut f32,
    prior_mask: *mut u8,
) -> c_int {
    guard(|| {
        // SAFETY: a live client or NULL, by the contract.
        let client = unsafe { client.as_ref() }.ok_or_else(|| Failure::null("client"))?;
        // SAFETY: as above.
        let map = unsafe { required_str(map, "map") }?;
        for (null, what) in [
            (local_map.is_null(), "local_map"),
            (prior_pos.is_null(), "prior_pos"),
            (prior_label.is_null(), "prior_label"),
            (prior_mask.is_null(), "prior_mask"),
        ] {
            if null {
                return Err(Failure::null(what));
            }
        }
        let pose = Pose2::new(x_m, y_m, yaw_rad).map_err(|e| Failure::invalid(e.to_string()))?;
        let (code, ()) = client.read_priors(map, &pose, |priors| {
            // SAFETY: each buffer is valid for writing its length by the contract, and not
            // NULL (checked above); they are the caller's, distinct from the library's memory.
            let (local, pos, label, mask) = unsafe {
                (
                    std::slice::from_raw_parts_mut(local_map, HRMAP_LOCAL_MAP_LEN),
                    std::slice::from_raw_parts_mut(prior_pos, HRMAP_PRIOR_CELLS),
                    std::slice::from_raw_parts_mut(prior_label, HRMAP_PRIOR_CELLS * CHANNELS),
                    std::slice::from_raw_parts_mut(prior_mask, HRMAP_PRIOR_CELLS),
                )
            };
            write_priors(priors, local, pos, label, mask);
        })?;
        Ok(code)
    })
}

/// Writes `priors` into the four buffers of `hrmap_local_map`, in its layout: the local map
/// and the labels as 0.0/1.0, the cells as they are, the mask as 0/1 (public so that the
/// benchmark's Rust side does the same copy).
pub fn write_priors(
    priors: &Priors,
    local_map: &mut [f32],
    prior_pos: &mut [i64],
    prior_label: &mut [f32],
    prior_mask: &mut [u8],
) {
    for (d, &s) in local_map.iter_mut().zip(priors.local.as_slice()) {
        *d = f32::from(s);
    }
    prior_pos.copy_from_slice(priors.query.cells());
    for (d, &s) in prior_label.iter_mut().zip(priors.query.labels()) {
        *d = f32::from(s);
    }
    for (d, &s) in prior_mask.iter_mut().zip(priors.query.mask()) {
        *d = u8::from(s);
    }
}

/// Sets how long `hrmap_local_map` waits for its refresh before answering from the cached
/// tiles (default 50 ms; at least 1 ms).
///
/// # Safety
/// `client` is a live client.
#[no_mangle]
pub unsafe extern "C" fn hrmap_set_refresh_timeout(
    client: *mut hrmap_client,
    timeout_ms: u32,
) -> c_int {
    guard(|| {
        // SAFETY: a live client or NULL, by the contract.
        let client = unsafe { client.as_ref() }.ok_or_else(|| Failure::null("client"))?;
        let timeout = crate::options::refresh_timeout(timeout_ms)?;
        let mut reads = client.reads.lock().unwrap_or_else(|p| p.into_inner());
        reads.refresh_timeout = timeout;
        Ok(HRMAP_OK)
    })
}

/// Queues one frame's raster for upload to map `map` and returns at once (never waits on the
/// network; the queue sends, retries with backoff, and drops its oldest upload when full).
/// `raster` is `HRMAP_RASTER_LEN` bytes of 0 or 1, `[3, 200, 100]` in the local layout
/// (channel; row `r` at ego x = 30 - (r + 0.5) * 0.3 m, front first; column `c` at ego y =
/// 15 - (c + 0.5) * 0.3 m, left first: docs/DESIGN.md), as the
/// ego at `(x_m, y_m, yaw_rad)` saw it at `timestamp_ns`. A value other than 0 or 1 is refused
/// with `HRMAP_ERR_INVALID_ARGUMENT` and nothing is queued. Under the client's strategy
/// (`hrmap_options::upload_strategy`): every frame is one upload named `upload_id` (a retry
/// with the same id is applied once); compact strategies fuse the frames of each map and
/// vehicle and queue a compact upload every `compact_every_m` driven, named
/// `{vehicle_id}-{client start ns}-c{n}` (`upload_id` is then unused; the first frame of a
/// map the client has not read yet reads its policy, one round trip); read-only queues nothing.
///
/// # Safety
/// `client` is a live client; the strings NUL-terminated; `raster` NULL or valid for reading
/// `HRMAP_RASTER_LEN` bytes.
#[no_mangle]
pub unsafe extern "C" fn hrmap_upload_raster(
    client: *mut hrmap_client,
    map: *const c_char,
    vehicle_id: *const c_char,
    upload_id: *const c_char,
    timestamp_ns: i64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    raster: *const u8,
) -> c_int {
    guard(|| {
        // SAFETY: a live client or NULL, by the contract.
        let client = unsafe { client.as_ref() }.ok_or_else(|| Failure::null("client"))?;
        // SAFETY: the strings by the contract.
        let (map, vehicle_id, upload_id) = unsafe {
            (
                required_str(map, "map")?,
                required_str(vehicle_id, "vehicle_id")?,
                required_str(upload_id, "upload_id")?,
            )
        };
        if raster.is_null() {
            return Err(Failure::null("raster"));
        }
        // SAFETY: not NULL, and readable for its length by the contract.
        let values = unsafe { std::slice::from_raw_parts(raster, HRMAP_RASTER_LEN) };
        let raster = LocalRaster::from_values(values.to_vec())
            .map_err(|e| Failure::invalid(format!("raster: {e}")))?;
        let pose = Pose2::new(x_m, y_m, yaw_rad).map_err(|e| Failure::invalid(e.to_string()))?;
        client.upload_frame(map, vehicle_id, upload_id, timestamp_ns, pose, &raster)
    })
}

/// Queues what compact strategies have fused so far, then waits until every upload queued is
/// acknowledged by the server (`HRMAP_OK`) or `timeout_ms` passed (`HRMAP_ERR_TIMEOUT`, with
/// the queue's last error when it has one).
///
/// # Safety
/// `client` is a live client.
#[no_mangle]
pub unsafe extern "C" fn hrmap_flush(client: *mut hrmap_client, timeout_ms: u32) -> c_int {
    guard(|| {
        // SAFETY: a live client or NULL, by the contract.
        let client = unsafe { client.as_ref() }.ok_or_else(|| Failure::null("client"))?;
        client.flush(Duration::from_millis(u64::from(timeout_ms)))
    })
}

/// Counters of a client's upload queue (written by `hrmap_upload_stats`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
#[allow(non_camel_case_types)]
pub struct hrmap_stats {
    /// Uploads accepted by `hrmap_upload_raster`.
    pub accepted: u64,
    /// Uploads the server acknowledged as applied now.
    pub applied: u64,
    /// Uploads the server acknowledged as applied before (a retry after a lost answer).
    pub duplicates: u64,
    /// Failed attempts that were retried.
    pub retries: u64,
    /// Oldest uploads dropped because the queue was full.
    pub dropped_full: u64,
    /// Uploads the server rejected as invalid (not retried).
    pub rejected: u64,
    /// Uploads queued or being sent now.
    pub pending: u64,
    /// Request bytes of every attempt sent, retries included.
    pub bytes_sent: u64,
}

/// Writes the client's upload counters into `*out`.
///
/// # Safety
/// `client` is a live client; `out` NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn hrmap_upload_stats(
    client: *mut hrmap_client,
    out: *mut hrmap_stats,
) -> c_int {
    guard(|| {
        // SAFETY: a live client or NULL, by the contract.
        let client = unsafe { client.as_ref() }.ok_or_else(|| Failure::null("client"))?;
        if out.is_null() {
            return Err(Failure::null("out"));
        }
        let s = client.upload_stats();
        let stats = hrmap_stats {
            accepted: s.accepted,
            applied: s.applied,
            duplicates: s.duplicates,
            retries: s.retries,
            dropped_full: s.dropped_full,
            rejected: s.rejected,
            pending: s.pending,
            bytes_sent: s.bytes_sent,
        };
        // SAFETY: not NULL, and writable by the contract.
        unsafe { *out = stats };
        Ok(HRMAP_OK)
    })
}
