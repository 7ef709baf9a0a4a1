//! The drive loop: per frame, in HRMapNet's order, refresh the tiles around the pose and build
//! the priors, perceive, rasterize the predicted elements and queue the upload, timing every
//! stage. The network never stalls a frame: the refresh has a deadline (after which the
//! priors come from the tiles already cached, and the frame says so), and uploads go through
//! the non-blocking [`UploadQueue`].

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use hrmap_core::{
    LocalRaster, MapElement, Policy, Pose2, Priors, Rasterizer, DEFAULT_HALF_WIDTH_M, QUERY_CELLS,
};

use crate::cache::{CacheConfig, TileCache};
use crate::compact::{Compactor, UploadStrategy};
use crate::connection::MapConnection;
use crate::error::{ClientError, Result};
use crate::perception::Perception;
use crate::uploader::{EncodedUpload, Enqueued, UploadQueue, UploadQueueConfig, UploadStats};

/// How a vehicle drives.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveConfig {
    /// The map to read and update.
    pub map: String,
    /// This vehicle's id (sent with every upload).
    pub vehicle_id: String,
    /// Upload ids are `{prefix}-{frame}`; the default prefix is `{vehicle_id}-{start time in
    /// ns}`, unique per run, so a restarted vehicle never reuses an id.
    pub upload_id_prefix: Option<String>,
    /// Half width of rasterized strokes, metres.
    pub half_width_m: f64,
    /// Longest wait for the tile refresh of a frame before using the cached tiles.
    pub refresh_timeout: Duration,
    /// Query-prior slots (the model contract's K).
    pub query_capacity: usize,
    /// zstd-compress uploads.
    pub compress: bool,
    /// Tile cache bound and prefetch.
    pub cache: CacheConfig,
    /// Upload queue size and retries.
    pub uploads: UploadQueueConfig,
    /// One upload per frame, or fused compact uploads.
    pub strategy: UploadStrategy,
}

impl DriveConfig {
    /// Defaults for `map` and `vehicle_id`: 0.45 m half width, 50 ms refresh deadline,
    /// K = 5,000, compressed uploads, the default cache and queue, and the default upload
    /// strategy ([`UploadStrategy::default`]: compact uploads every 200 m, fused by vote).
    pub fn new(map: impl Into<String>, vehicle_id: impl Into<String>) -> Self {
        Self {
            map: map.into(),
            vehicle_id: vehicle_id.into(),
            upload_id_prefix: None,
            half_width_m: DEFAULT_HALF_WIDTH_M,
            refresh_timeout: Duration::from_millis(50),
            query_capacity: QUERY_CELLS,
            compress: true,
            cache: CacheConfig::default(),
            uploads: UploadQueueConfig::default(),
            strategy: UploadStrategy::default(),
        }
    }
}

/// Wall time of each stage of a frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageTimings {
    /// Tile refresh (network round trip, bounded by the refresh deadline).
    pub refresh: Duration,
    /// Building the priors from cached tiles.
    pub priors: Duration,
    /// The perception stage (the model).
    pub perceive: Duration,
    /// Rasterizing the predicted elements.
    pub rasterize: Duration,
    /// Encoding the upload and queueing it.
    pub upload: Duration,
}

impl StageTimings {
    /// The client's own work in a frame: priors, rasterizing, encoding and queueing (neither
    /// the network nor the model).
    pub fn overhead(&self) -> Duration {
        self.priors + self.rasterize + self.upload
    }
}

/// Whether a frame's priors reflect the server's current tiles.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Freshness {
    /// The refresh succeeded; `fetched` tiles had changed.
    Fresh {
        /// Tiles received.
        fetched: usize,
    },
    /// The refresh failed or missed its deadline; the priors come from the cached tiles.
    Stale {
        /// Why.
        reason: String,
    },
}

/// What one frame did.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameReport {
    /// Frame number in this run, from 0.
    pub frame: u64,
    /// The id its upload carries (under the compact strategy, the last compact upload queued
    /// in this frame, or empty when the frame was only fused).
    pub upload_id: String,
    /// Elements rasterized.
    pub elements: usize,
    /// Elements perception returned that were invalid (fewer than 2 points, non-finite or
    /// far coordinates) and were left out.
    pub invalid_elements: usize,
    /// Whether the priors were fresh.
    pub freshness: Freshness,
    /// What the upload queue did with the upload.
    pub enqueued: Enqueued,
    /// Time per stage.
    pub timings: StageTimings,
}

/// One vehicle: a connection, a tile cache, priors, a perception stage, a rasterizer and an
/// upload queue.
pub struct Vehicle<P: Perception> {
    conn: MapConnection,
    cache: TileCache,
    uploads: UploadQueue,
    perception: P,
    priors: Priors,
    rasterizer: Rasterizer,
    raster: LocalRaster,
    valid: Vec<MapElement>,
    config: DriveConfig,
    id_prefix: String,
    frame: u64,
    /// The compact strategy's fused frames (None: every frame is uploaded).
    compactor: Option<Compactor>,
    /// Compact uploads queued so far.
    compact_sent: u64,
}

impl<P: Perception> Vehicle<P> {
    /// Asks the server for the map's policy, then starts (the upload sender runs on the
    /// current tokio runtime).
    pub async fn connect(
        mut conn: MapConnection,
        perception: P,
        config: DriveConfig,
    ) -> Result<Self> {
        let info = conn.get_map(&config.map).await?;
        Self::with_policy(conn, info.policy, perception, config)
    }

    /// Starts with a known policy (no round trip; the server may be down).
    pub fn with_policy(
        conn: MapConnection,
        policy: Policy,
        perception: P,
        config: DriveConfig,
    ) -> Result<Self> {
        let mut cache = TileCache::new(config.cache)?;
        cache.add_map(&config.map, policy);
        let uploads = UploadQueue::spawn(conn.clone(), config.uploads)?;
        let id_prefix = config.upload_id_prefix.clone().unwrap_or_else(|| {
            let ns = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos());
            format!("{}-{ns}", config.vehicle_id)
        });
        let compactor = match config.strategy {
            UploadStrategy::EveryFrame | UploadStrategy::ReadOnly => None,
            UploadStrategy::Compact(c) => Some(Compactor::new(policy, c)?),
        };
        Ok(Self {
            conn,
            cache,
            uploads,
            perception,
            priors: Priors::new(config.query_capacity)?,
            rasterizer: Rasterizer::new(config.half_width_m)?,
            raster: LocalRaster::zeros(),
            valid: Vec::new(),
            config,
            id_prefix,
            frame: 0,
            compactor,
            compact_sent: 0,
        })
    }

    /// Runs one frame at `pose`: refresh → priors → perceive → rasterize → upload. A failure
    /// of the perception stage skips the frame's upload and is returned; the network never
    /// fails a frame (see [`Freshness`] and the upload queue's counters).
    pub async fn step(
        &mut self,
        frame: &P::Frame,
        pose: Pose2,
        timestamp_ns: i64,
    ) -> Result<FrameReport> {
        let mut timings = StageTimings::default();

        let t = Instant::now();
        let refresh = tokio::time::timeout(
            self.config.refresh_timeout,
            self.cache.refresh(&mut self.conn, &self.config.map, &pose),
        )
        .await;
        let freshness = match refresh {
            Ok(Ok(r)) => Freshness::Fresh { fetched: r.fetched },
            Ok(Err(e)) => Freshness::Stale {
                reason: e.to_string(),
            },
            Err(_) => Freshness::Stale {
                reason: format!("no answer within {:?}", self.config.refresh_timeout),
            },
        };
        timings.refresh = t.elapsed();

        let t = Instant::now();
        self.cache
            .priors_into(&self.config.map, &pose, &mut self.priors)?;
        timings.priors = t.elapsed();

        let t = Instant::now();
        let elements = self
            .perception
            .perceive(frame, &pose, &self.priors)
            .map_err(ClientError::Perception)?;
        timings.perceive = t.elapsed();

        let t = Instant::now();
        let before = elements.len();
        self.valid.clear();
        self.valid
            .extend(elements.into_iter().filter(|e| e.validate().is_ok()));
        let invalid_elements = before - self.valid.len();
        self.rasterizer
            .rasterize_into(&self.valid, &mut self.raster)?;
        timings.rasterize = t.elapsed();

        let t = Instant::now();
        let (upload_id, enqueued) = match self.compactor.as_mut() {
            None if matches!(self.config.strategy, UploadStrategy::ReadOnly) => {
                (String::new(), Enqueued::ReadOnly)
            }
            None => {
                let upload_id = format!("{}-{}", self.id_prefix, self.frame);
                let encoded = EncodedUpload::encode(
                    &self.config.map,
                    &self.config.vehicle_id,
                    &upload_id,
                    timestamp_ns,
                    pose,
                    &self.raster,
                    self.config.compress,
                );
                (upload_id, self.uploads.enqueue(encoded)?)
            }
            Some(c) => {
                c.add_frame(&pose, &self.raster.pixel_masks(), timestamp_ns);
                if c.due() {
                    self.flush_compact()?
                } else {
                    (String::new(), Enqueued::Fused)
                }
            }
        };
        timings.upload = t.elapsed();

        let report = FrameReport {
            frame: self.frame,
            upload_id,
            elements: self.valid.len(),
            invalid_elements,
            freshness,
            enqueued,
            timings,
        };
        self.frame += 1;
        Ok(report)
    }

    /// The priors of the last frame.
    pub fn priors(&self) -> &Priors {
        &self.priors
    }

    /// The raster of the last frame's elements (what was uploaded).
    pub fn last_raster(&self) -> &LocalRaster {
        &self.raster
    }

    /// The tile cache.
    pub fn cache(&self) -> &TileCache {
        &self.cache
    }

    /// The upload queue.
    pub fn uploads(&self) -> &UploadQueue {
        &self.uploads
    }

    /// The perception stage.
    pub fn perception_mut(&mut self) -> &mut P {
        &mut self.perception
    }

    /// Under the compact strategy, queues what was fused since the last compact upload (as
    /// one or more uploads; none when nothing would change); returns the last id queued and
    /// what the queue did with it, or `(String::new(), Enqueued::Fused)` when nothing was
    /// queued. Does nothing under the every-frame strategy.
    pub fn flush_compact(&mut self) -> Result<(String, Enqueued)> {
        let Some(c) = self.compactor.as_mut() else {
            return Ok((String::new(), Enqueued::Fused));
        };
        let level = match self.config.strategy {
            UploadStrategy::Compact(cfg) => cfg.zstd_level,
            UploadStrategy::EveryFrame | UploadStrategy::ReadOnly => {
                unreachable!("a compactor exists only when compact")
            }
        };
        let (cache, map) = (&self.cache, self.config.map.as_str());
        let pending = c.take_versioned(&cache.view(map)?, &|key| cache.version(map, key));
        let mut last = (String::new(), Enqueued::Fused);
        for p in pending {
            let upload_id = format!("{}-c{}", self.id_prefix, self.compact_sent);
            self.compact_sent += 1;
            let encoded = EncodedUpload::encode_compact(
                &self.config.map,
                &self.config.vehicle_id,
                &upload_id,
                p.timestamp_ns,
                p.pose,
                &p.update,
                level,
            );
            last = (upload_id, self.uploads.enqueue(encoded)?);
        }
        Ok(last)
    }

    /// Queues what the compact strategy has fused ([`Self::flush_compact`]), then flushes the
    /// upload queue (retrying until `timeout`) and returns its final counters.
    pub async fn shutdown(self, timeout: Duration) -> UploadStats {
        self.finish(timeout).await.0
    }

    /// [`Self::shutdown`], handing the perception stage back (to drive on with it).
    pub async fn finish(mut self, timeout: Duration) -> (UploadStats, P) {
        if let Err(e) = self.flush_compact() {
            tracing::warn!(error = %e, "the last compact upload could not be queued");
        }
        (self.uploads.shutdown(timeout).await, self.perception)
    }
}
