//! The HRMap vehicle client: a connection to the map service, a versioned tile cache, the local
//! prior at a pose (retrieved exactly as the server's map defines it), uploads with retries on
//! the same upload id, and the `hrmap` CLI's commands.
//!
//! ```no_run
//! # async fn demo() -> hrmap_client::Result<()> {
//! use hrmap_client::{MapConnection, TileCache};
//! use hrmap_core::Pose2;
//!
//! let mut conn = MapConnection::connect("http://127.0.0.1:50051").await?;
//! let info = conn.get_map("boston-seaport").await?;
//! let mut cache = TileCache::new(&info.name, info.policy);
//! let pose = Pose2::new(600.0, 1600.0, 0.5)?;
//! cache.refresh(&mut conn, &pose).await?;          // only changed tiles travel
//! let prior = cache.local_values(&pose).threshold(info.policy.params.s_th);
//! assert_eq!(prior.as_slice().len(), 3 * 200 * 100);
//! # Ok(()) }
//! ```

mod cache;
pub mod commands;
mod connection;
mod error;
pub mod npy;
mod poses;
mod retry;

pub use cache::TileCache;
pub use connection::{MapConnection, MapInfo, TileSelector, TilesReply, Upload, UploadAck};
pub use error::{ClientError, Result};
pub use poses::{parse_poses, read_poses};
pub use retry::{upload_with_retry, RetryPolicy};
