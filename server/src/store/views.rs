//! Reads for the viewer and for map export: the latest uploads' poses and the poses of the log
//! after a sequence number (tile versions are in `tiles.rs`).

use hrmap_core::{Pose2, TileKey};
use sqlx::Row;

use super::Store;
use crate::error::{Result, ServerError};

/// An upload as the viewer shows it: who, when and where.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadPose {
    /// Commit order.
    pub seq: u64,
    /// Uploading vehicle.
    pub vehicle_id: String,
    /// Client timestamp, ns.
    pub timestamp_ns: i64,
    /// Pose of the ego in the map.
    pub pose: Pose2,
}

impl Store {
    /// The map's last `limit` uploads, newest first.
    pub async fn recent_uploads(&self, map_id: i64, limit: u32) -> Result<Vec<UploadPose>> {
        let rows = sqlx::query(
            "SELECT seq, vehicle_id, timestamp_ns, x_m, y_m, yaw_rad FROM uploads \
             WHERE map_id = $1 ORDER BY seq DESC LIMIT $2",
        )
        .bind(map_id)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(upload_pose).collect()
    }

    /// The tiles of each of the map's compact uploads after `seq`, in commit order (their
    /// payloads decoded; rows whose payload compaction removed are left out).
    pub async fn compact_tiles_after(
        &self,
        map_id: i64,
        seq: u64,
    ) -> Result<Vec<(u64, Vec<TileKey>)>> {
        let rows = sqlx::query(
            "SELECT seq, raster FROM uploads WHERE map_id = $1 AND seq > $2 AND compact \
             ORDER BY seq",
        )
        .bind(map_id)
        .bind(seq as i64)
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        for row in &rows {
            let seq = row.try_get::<i64, _>(0)? as u64;
            let raster: Vec<u8> = row.try_get(1)?;
            if raster.is_empty() {
                continue;
            }
            let update = hrmap_core::CompactUpdate::decode(&raster)
                .map_err(|e| ServerError::Corrupt(format!("upload {seq}: {e}")))?;
            out.push((seq, update.keys()));
        }
        Ok(out)
    }

    /// The map's uploads after `seq`, in commit order, without their rasters.
    pub async fn upload_poses_after(&self, map_id: i64, seq: u64) -> Result<Vec<UploadPose>> {
        let rows = sqlx::query(
            "SELECT seq, vehicle_id, timestamp_ns, x_m, y_m, yaw_rad FROM uploads \
             WHERE map_id = $1 AND seq > $2 ORDER BY seq",
        )
        .bind(map_id)
        .bind(seq as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(upload_pose).collect()
    }
}

fn upload_pose(row: &sqlx::any::AnyRow) -> Result<UploadPose> {
    let seq = row.try_get::<i64, _>(0)? as u64;
    let pose = Pose2::stored(row.try_get(3)?, row.try_get(4)?, row.try_get(5)?)
        .map_err(|e| ServerError::Corrupt(format!("upload {seq}: stored pose: {e}")))?;
    Ok(UploadPose {
        seq,
        vehicle_id: row.try_get(1)?,
        timestamp_ns: row.try_get(2)?,
        pose,
    })
}
