//! Argoverse 2 ego poses: `city_SE3_egovehicle.feather` (Arrow IPC: `timestamp_ns`, `qw`,
//! `qx`, `qy`, `qz`, `tx_m`, `ty_m`, `tz_m`; city frame), reduced to DESIGN.md's 2-D poses
//! (the yaw of the rotation).

use std::path::Path;

use arrow_array::{Array, Float64Array, Int64Array};
use hrmap_core::Pose2;

use super::columns::column;
use crate::error::{CliError, Result};

/// One timestamped pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedPose {
    /// Nanoseconds.
    pub timestamp_ns: i64,
    /// City-frame pose.
    pub pose: Pose2,
}

/// Yaw (radians) of a rotation quaternion `w, x, y, z`.
pub fn yaw_of_quaternion(w: f64, x: f64, y: f64, z: f64) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Reads the poses of a feather file, in timestamp order.
pub fn read_poses_feather(path: &Path) -> Result<Vec<TimedPose>> {
    let bytes = std::fs::read(path).map_err(|source| CliError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_poses_feather(path, &bytes)
}

/// The poses of a feather file's bytes (`path` names it in errors), in timestamp order.
pub fn parse_poses_feather(path: &Path, bytes: &[u8]) -> Result<Vec<TimedPose>> {
    let bad = |reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    };
    let reader = arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(bytes), None)
        .map_err(|e| bad(e.to_string()))?;
    let mut out = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| bad(e.to_string()))?;
        let ts = column::<Int64Array>(&batch, "timestamp_ns", path)?;
        let f = |name| column::<Float64Array>(&batch, name, path);
        let (qw, qx, qy, qz, tx, ty) = (
            f("qw")?,
            f("qx")?,
            f("qy")?,
            f("qz")?,
            f("tx_m")?,
            f("ty_m")?,
        );
        for i in 0..batch.num_rows() {
            if ts.is_null(i) || [qw, qx, qy, qz, tx, ty].iter().any(|c| c.is_null(i)) {
                return Err(bad(format!("row {i} has a null value")));
            }
            let yaw = yaw_of_quaternion(qw.value(i), qx.value(i), qy.value(i), qz.value(i));
            let pose = Pose2::new(tx.value(i), ty.value(i), yaw)
                .map_err(|e| bad(format!("row {i}: {e}")))?;
            out.push(TimedPose {
                timestamp_ns: ts.value(i),
                pose,
            });
        }
    }
    out.sort_by_key(|p| p.timestamp_ns);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_of_a_rotation_about_z() {
        let half = 0.3f64;
        assert!((yaw_of_quaternion(half.cos(), 0.0, 0.0, half.sin()) - 0.6).abs() < 1e-12);
        assert_eq!(yaw_of_quaternion(1.0, 0.0, 0.0, 0.0), 0.0);
    }
}
