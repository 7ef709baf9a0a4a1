//! The HRMap vehicle library: what vehicle software links to use the crowdsourced map. The
//! `hrmap` command line, file formats, dataset readers and replays live in `hrmap-cli`.
//!
//! - [`MapConnection`]: typed gRPC calls to the map service; [`ConnectOptions`] for TLS
//!   (`https://` URLs, the server's CA), a client certificate (servers with `--auth mtls`)
//!   or a bearer token (`--auth tokens`).
//! - [`TileCache`]: tiles keyed by map and tile with versions, refreshed by pose (only changed
//!   tiles travel), prefetched along the heading, bounded in bytes with LRU eviction.
//! - [`Priors`] (from `hrmap-core`): the feature-aggregation prior (local map `[3, 200, 100]`,
//!   thresholded and raw) and the query-initialization prior (0.6 m cells, padded with a mask).
//! - [`Rasterizer`]: vectorized elements back to the local raster that is uploaded.
//! - [`UploadQueue`]: uploads that never block the caller, retried on the same id.
//! - [`Perception`] and [`Vehicle`]: the drive loop in HRMapNet's order with per-stage timings.
//!
//! ```no_run
//! # async fn demo() -> hrmap_client::Result<()> {
//! use hrmap_client::{DriveConfig, MapConnection, Perception, PerceptionError, Vehicle};
//! use hrmap_core::{ElementClass, MapElement, Pose2, Priors};
//!
//! /// A stand-in for HRMapNet: one divider along the heading.
//! struct StraightAhead;
//! impl Perception for StraightAhead {
//!     type Frame = ();
//!     fn perceive(&mut self, _: &(), _: &Pose2, priors: &Priors)
//!         -> Result<Vec<MapElement>, PerceptionError> {
//!         let _soft = priors.values.as_slice(); // raw values; priors.local is 0/1
//!         let _cells = priors.query.cells();    // [5000] indices r*50+c, -1 padded
//!         Ok(vec![MapElement::new(ElementClass::Divider, vec![[-30.0, 1.8], [30.0, 1.8]])])
//!     }
//! }
//!
//! let conn = MapConnection::connect("http://127.0.0.1:50051").await?;
//! // Over TLS, as a vehicle with its own certificate (a server with --auth mtls):
//! let tls = hrmap_client::ConnectOptions::from_files(
//!     Some("ca.crt".as_ref()),
//!     Some("car-7.crt".as_ref()),
//!     Some("car-7.key".as_ref()),
//! )?;
//! let _secure = MapConnection::connect_lazy_with("https://maps.example:50051", &tls)?;
//! let config = DriveConfig::new("boston-seaport", "car-7");
//! let mut vehicle = Vehicle::connect(conn, StraightAhead, config).await?;
//! for (i, yaw) in [0.0, 0.01, 0.02].into_iter().enumerate() {
//!     let pose = Pose2::new(600.0 + 2.0 * i as f64, 1600.0, yaw)?;
//!     let report = vehicle.step(&(), pose, i as i64 * 100_000_000).await?;
//!     println!("frame {}: overhead {:?}", report.frame, report.timings.overhead());
//! }
//! let stats = vehicle.shutdown(std::time::Duration::from_secs(10)).await;
//! assert_eq!(stats.pending, 0);
//! # Ok(()) }
//! ```

mod cache;
mod compact;
mod connection;
mod drive;
mod error;
pub mod onnx;
mod perception;
mod retry;
mod tls;
mod uploader;

pub use cache::{
    CacheConfig, CacheStats, CachedMap, RefreshPlan, RefreshReport, TileCache, MIN_CACHE_BYTES,
};
pub use compact::{
    CompactConfig, Compactor, Fusion, PendingCompact, UploadStrategy, DEFAULT_SETTLE,
};
pub use connection::{MapConnection, Upload};
pub use drive::{DriveConfig, FrameReport, Freshness, StageTimings, Vehicle};
pub use error::{ClientError, Result};
pub use hrmap_core::{Priors, QueryPrior, Rasterizer};
pub use hrmap_proto::{
    Bytes, CreateMap, ImportChunk, MapInfo, TileSelector, TilesReply, UploadAck, UploadRequest,
};
pub use perception::{Perception, PerceptionError};
pub use retry::{upload_with_retry, Backoff, RetryPolicy};
pub use tls::ConnectOptions;
pub use uploader::{EncodedUpload, Enqueued, UploadQueue, UploadQueueConfig, UploadStats};
