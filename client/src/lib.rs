//! The HRMap vehicle library: what vehicle software links to use the crowdsourced map. The
//! `hrmap` command line, file formats, dataset readers and replays live in `hrmap-cli`.
//!
//! The drive path is at the top: a [`Vehicle`] runs the loop (refresh the tiles around the
//! pose, build HRMapNet's two priors, perceive, upload) with a [`DriveConfig`] and any
//! [`Perception`] (HRMapNet in ONNX Runtime is [`onnx::OnnxPerception`]) over a
//! [`MapConnection`] made by [`MapConnection::builder`] (URL, TLS, token, now or on first use).
//! Errors are [`ClientError`]. The building blocks stay available in their modules:
//! [`cache`] (the tile cache), [`upload`] (strategies, the queue, the compactor),
//! [`connection`] (the builder, map administration, the wire types), [`report`] (what a step
//! reports) and [`onnx`].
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
//! // Over TLS as a vehicle with its own certificate (a server with --auth mtls), connecting on
//! // first use so that the vehicle starts even while the server is unreachable:
//! let conn = MapConnection::builder("https://maps.example:50051")
//!     .tls_files(
//!         Some("ca.crt".as_ref()),
//!         Some("car-7.crt".as_ref()),
//!         Some("car-7.key".as_ref()),
//!     )?
//!     .lazy()?;
//! // Compact uploads fused by vote every 200 m: the default strategy.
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

pub mod cache;
mod compact;
pub mod connection;
mod drive;
mod error;
pub mod onnx;
mod perception;
mod retry;
mod tls;
mod uploader;

pub use connection::MapConnection;
pub use drive::{DriveConfig, Vehicle};
pub use error::{ClientError, Result};
pub use perception::{Perception, PerceptionError};

/// The drive loop's reports: what [`Vehicle::step`] says of a frame.
pub mod report {
    pub use crate::drive::{FrameReport, Freshness, StageTimings};
}

/// Uploads: how a vehicle sends what it saw ([`upload::UploadStrategy`], compact uploads by
/// default), the non-blocking queue that sends and retries them, and the compactor that fuses
/// frames.
pub mod upload {
    pub use crate::compact::{
        CompactConfig, Compactor, Fusion, PendingCompact, UploadStrategy, DEFAULT_SETTLE,
    };
    pub use crate::connection::Upload;
    pub use crate::retry::{send_with_retry, upload_with_retry, Backoff, RetryPolicy};
    pub use crate::uploader::{
        EncodedUpload, Enqueued, UploadQueue, UploadQueueConfig, UploadStats,
    };
}
