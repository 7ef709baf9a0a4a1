//! A client's uploads under its strategy: every frame queued under its id, frames fused into
//! compact uploads (one compactor per map and vehicle, as the Rust `Vehicle` fuses them), or
//! nothing sent (read-only).

use std::collections::HashMap;
use std::ffi::c_int;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use ::hrmap_client::upload::{Compactor, EncodedUpload, Enqueued, UploadQueue, UploadStrategy};
use hrmap_core::{LocalRaster, Pose2};

use crate::client::Reads;
use crate::codes::*;
use crate::ffi::Failure;

/// The queue and what feeds it.
pub(crate) struct Uploads {
    pub(crate) queue: UploadQueue,
    strategy: UploadStrategy,
    fused: Mutex<Fused>,
}

/// The compactors, by map and vehicle, and how their uploads are named:
/// `{vehicle}-{prefix}-c{n}`, the prefix the client's start time in ns (unique per run, so a
/// restarted vehicle never reuses an id).
struct Fused {
    compactors: HashMap<(String, String), Compactor>,
    prefix: u128,
    sent: u64,
}

impl Uploads {
    pub(crate) fn new(queue: UploadQueue, strategy: UploadStrategy) -> Self {
        let prefix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        Self {
            queue,
            strategy,
            fused: Mutex::new(Fused {
                compactors: HashMap::new(),
                prefix,
                sent: 0,
            }),
        }
    }

    /// One frame's raster, checked, under the strategy.
    #[allow(clippy::too_many_arguments)] // the C call's arguments, passed on
    pub(crate) fn frame(
        &self,
        reads: &Mutex<Reads>,
        map: &str,
        vehicle_id: &str,
        upload_id: &str,
        timestamp_ns: i64,
        pose: Pose2,
        raster: &LocalRaster,
    ) -> Result<c_int, Failure> {
        match self.strategy {
            UploadStrategy::ReadOnly => Ok(HRMAP_OK),
            UploadStrategy::EveryFrame => {
                let upload = EncodedUpload::encode(
                    map,
                    vehicle_id,
                    upload_id,
                    timestamp_ns,
                    pose,
                    raster,
                    true,
                );
                self.enqueue(upload)
            }
            UploadStrategy::Compact(config) => {
                let mut fused = self.fused.lock().unwrap_or_else(|p| p.into_inner());
                let key = (map.to_owned(), vehicle_id.to_owned());
                if !fused.compactors.contains_key(&key) {
                    let policy = {
                        let mut reads = reads.lock().unwrap_or_else(|p| p.into_inner());
                        reads.policy(map)?
                    };
                    let c = Compactor::new(policy, config)?;
                    fused.compactors.insert(key.clone(), c);
                }
                let due = {
                    let c = fused.compactors.get_mut(&key).expect("inserted above");
                    c.add_frame(&pose, &raster.pixel_masks(), timestamp_ns);
                    c.due()
                };
                if due {
                    self.send_fused(&mut fused, reads, &key, config.zstd_level)?;
                }
                Ok(HRMAP_OK)
            }
        }
    }

    /// Queues what every compactor has fused (before a flush waits).
    pub(crate) fn send_all_fused(&self, reads: &Mutex<Reads>) -> Result<(), Failure> {
        let UploadStrategy::Compact(config) = self.strategy else {
            return Ok(());
        };
        let mut fused = self.fused.lock().unwrap_or_else(|p| p.into_inner());
        let keys: Vec<_> = fused.compactors.keys().cloned().collect();
        for key in keys {
            self.send_fused(&mut fused, reads, &key, config.zstd_level)?;
        }
        Ok(())
    }

    fn send_fused(
        &self,
        fused: &mut Fused,
        reads: &Mutex<Reads>,
        key: &(String, String),
        level: i32,
    ) -> Result<(), Failure> {
        let (map, vehicle_id) = key;
        let pending = {
            let reads = reads.lock().unwrap_or_else(|p| p.into_inner());
            let Some(c) = fused.compactors.get_mut(key) else {
                return Ok(());
            };
            let view = reads.cache.view(map)?;
            c.take_versioned(&view, &|k| reads.cache.version(map, k))
        };
        for p in pending {
            let upload_id = format!("{vehicle_id}-{}-c{}", fused.prefix, fused.sent);
            fused.sent += 1;
            let upload = EncodedUpload::encode_compact(
                map,
                vehicle_id,
                &upload_id,
                p.timestamp_ns,
                p.pose,
                &p.update,
                level,
            );
            self.enqueue(upload)?;
        }
        Ok(())
    }

    /// Queues `upload`; when the queue is full its oldest upload is dropped (counted in
    /// `hrmap_stats::dropped_full`).
    fn enqueue(&self, upload: EncodedUpload) -> Result<c_int, Failure> {
        let _: Enqueued = self.queue.enqueue(upload)?;
        Ok(HRMAP_OK)
    }
}
