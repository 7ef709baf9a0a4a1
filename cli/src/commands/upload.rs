//! `hrmap upload`: poses CSV + rasters `.npy` `[N, 3, 200, 100]` of 0/1, uploaded in file order,
//! each acknowledged before the next: as the vehicles' default strategy does (compact updates
//! fused by vote over every 200 m of the poses), or one raster per row.

use std::path::Path;

use hrmap_core::{LocalRaster, Pose2, LOCAL_COLS, LOCAL_LEN, LOCAL_ROWS};

use crate::error::{CliError, Result};
use crate::formats::{npy, read_poses};
use crate::progress::{stderr_is_terminal, Progress};
use hrmap_client::upload::{
    send_with_retry, upload_with_retry, Compactor, EncodedUpload, RetryPolicy, Upload,
    UploadStrategy,
};
use hrmap_client::MapConnection;
use hrmap_core::TileMap;

/// Options of an upload run.
#[derive(Debug, Clone)]
pub struct UploadOptions {
    /// Vehicle id sent with every upload.
    pub vehicle_id: String,
    /// Upload ids are `{id_prefix}-{row}`; rerunning with the same prefix is idempotent.
    pub id_prefix: String,
    /// zstd-compress the bit-packed rasters.
    pub compress: bool,
    /// Retries on transient failures.
    pub retry: RetryPolicy,
    /// One upload per row, or compact updates (ids `{id_prefix}-c{k}`).
    pub strategy: UploadStrategy,
}

/// What an upload run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UploadSummary {
    /// Rows (rasters) read and sent.
    pub rows: usize,
    /// Uploads applied.
    pub applied: usize,
    /// Uploads the server already had.
    pub duplicates: usize,
}

/// Reads and validates a rasters file: uint8 (or bool, or int64) `[N, 3, 200, 100]` of 0/1.
pub fn read_rasters(path: &Path) -> Result<Vec<LocalRaster>> {
    let a = npy::read(path)?;
    let bad = |reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    };
    if a.shape.len() != 4 || a.shape[1..] != [3, LOCAL_ROWS, LOCAL_COLS] {
        return Err(bad(format!(
            "shape {:?}; expected [N, 3, {LOCAL_ROWS}, {LOCAL_COLS}]",
            a.shape
        )));
    }
    // uint8 and bool hold one byte per value; int64 (numpy's default integer) is narrowed,
    // values other than 0 and 1 are rejected below.
    let values: Vec<u8> = match a.dtype {
        npy::Dtype::U8 | npy::Dtype::Bool => a.data,
        npy::Dtype::I64 => a
            .data
            .chunks_exact(8)
            .map(|b| {
                let v = i64::from_le_bytes(b.try_into().expect("8-byte chunk"));
                u8::try_from(v).unwrap_or(u8::MAX)
            })
            .collect(),
        npy::Dtype::F32 => {
            return Err(bad(
                "dtype float32; rasters are uint8, bool or int64 of 0/1".into(),
            ))
        }
    };
    values
        .chunks_exact(LOCAL_LEN)
        .enumerate()
        .map(|(n, chunk)| {
            LocalRaster::from_values(chunk.to_vec()).map_err(|e| bad(format!("raster {n}: {e}")))
        })
        .collect()
}

/// Uploads every `(pose, raster)` pair in file order. Everything is validated before the
/// first upload, so a bad file uploads nothing.
pub async fn upload_files(
    conn: &mut MapConnection,
    map: &str,
    poses_path: &Path,
    rasters_path: &Path,
    options: &UploadOptions,
) -> Result<UploadSummary> {
    let poses: Vec<Pose2> = read_poses(poses_path)?;
    let rasters = read_rasters(rasters_path)?;
    if poses.len() != rasters.len() {
        return Err(CliError::BadFile {
            path: rasters_path.display().to_string(),
            reason: format!(
                "{} rasters for {} poses in {}",
                rasters.len(),
                poses.len(),
                poses_path.display()
            ),
        });
    }
    let info = conn.get_map(map).await?;
    if let UploadStrategy::Compact(config) = options.strategy {
        return upload_compact(conn, map, &poses, &rasters, options, info.policy, config).await;
    }
    let mut summary = UploadSummary {
        rows: rasters.len(),
        ..UploadSummary::default()
    };
    // A bar on a terminal only: scripts reading stderr see no progress lines.
    let progress = Progress::new(
        "upload",
        "rasters",
        poses.len() as u64,
        stderr_is_terminal(),
    );
    for (n, (pose, raster)) in poses.iter().zip(&rasters).enumerate() {
        let upload_id = format!("{}-{n}", options.id_prefix);
        let timestamp_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let upload = Upload {
            map,
            vehicle_id: &options.vehicle_id,
            upload_id: &upload_id,
            timestamp_ns,
            pose: *pose,
            raster,
        };
        let ack = upload_with_retry(conn, &upload, options.compress, options.retry).await?;
        if ack.duplicate {
            summary.duplicates += 1;
        } else {
            summary.applied += 1;
        }
        progress.inc();
    }
    progress.finish();
    Ok(summary)
}

/// The rows fused into compact updates as a vehicle's compactor fuses its frames (one upload
/// every `config.every_m` of the poses' path and at the end), compared with the map the
/// updates already sent make from an empty one: the same files and prefix send the same
/// updates again, so a rerun is idempotent.
async fn upload_compact(
    conn: &mut MapConnection,
    map: &str,
    poses: &[Pose2],
    rasters: &[LocalRaster],
    options: &UploadOptions,
    policy: hrmap_core::Policy,
    config: hrmap_client::upload::CompactConfig,
) -> Result<UploadSummary> {
    let mut compactor = Compactor::new(policy, config)?;
    let mut sent = TileMap::new(policy);
    let mut summary = UploadSummary {
        rows: rasters.len(),
        ..UploadSummary::default()
    };
    let mut k = 0usize;
    for (n, (pose, raster)) in poses.iter().zip(rasters).enumerate() {
        compactor.add_frame(pose, &raster.pixel_masks(), n as i64);
        let last = n + 1 == poses.len();
        if !(compactor.due() || last) {
            continue;
        }
        for pending in compactor.take(&sent) {
            sent.apply_compact(&pending.update, 0);
            let encoded = EncodedUpload::encode_compact(
                map,
                &options.vehicle_id,
                &format!("{}-c{k}", options.id_prefix),
                pending.timestamp_ns,
                pending.pose,
                &pending.update,
                config.zstd_level,
            );
            k += 1;
            let ack = send_with_retry(conn, &encoded, options.retry).await?;
            if ack.duplicate {
                summary.duplicates += 1;
            } else {
                summary.applied += 1;
            }
        }
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rasters_in_every_dtype_and_bad_ones() {
        let dir = std::env::temp_dir().join(format!("hrmap-rasters-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut values = vec![0u8; LOCAL_LEN];
        values[7] = 1;
        let path = dir.join("u8.npy");
        let shape = [1, 3, LOCAL_ROWS, LOCAL_COLS];
        std::fs::write(&path, npy::encode(&shape, npy::Dtype::U8, &values)).unwrap();
        let expected = LocalRaster::from_values(values.clone()).unwrap();
        assert_eq!(read_rasters(&path).unwrap(), vec![expected.clone()]);
        let wide: Vec<u8> = values
            .iter()
            .flat_map(|&v| i64::from(v).to_le_bytes())
            .collect();
        let path = dir.join("i64.npy");
        std::fs::write(&path, npy::encode(&shape, npy::Dtype::I64, &wide)).unwrap();
        assert_eq!(read_rasters(&path).unwrap(), vec![expected]);
        // -1 as int64 is not a 0/1 value.
        let mut bad = wide.clone();
        bad[..8].copy_from_slice(&(-1i64).to_le_bytes());
        std::fs::write(&path, npy::encode(&shape, npy::Dtype::I64, &bad)).unwrap();
        assert!(read_rasters(&path)
            .unwrap_err()
            .to_string()
            .contains("raster 0"));
        // Wrong shape.
        let path = dir.join("shape.npy");
        std::fs::write(
            &path,
            npy::encode(&[3, LOCAL_ROWS, LOCAL_COLS], npy::Dtype::U8, &values),
        )
        .unwrap();
        assert!(read_rasters(&path)
            .unwrap_err()
            .to_string()
            .contains("expected [N, 3, 200, 100]"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
