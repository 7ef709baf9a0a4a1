//! Argoverse 2 ego poses: `city_SE3_egovehicle.feather` (Arrow IPC: `timestamp_ns`, `qw`,
//! `qx`, `qy`, `qz`, `tx_m`, `ty_m`, `tz_m`; city frame), reduced to DESIGN.md's 2-D poses
//! (the yaw of the rotation).

use std::path::Path;

use arrow_array::{Array, Float64Array, Int64Array, RecordBatch};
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
    check_blocks(bytes).map_err(bad)?;
    let batches = super::guard::guarded(|| {
        arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(bytes), None)
            .and_then(|reader| reader.collect::<std::result::Result<Vec<RecordBatch>, _>>())
    })
    .map_err(bad)?
    .map_err(|e| bad(e.to_string()))?;
    let mut out = Vec::new();
    for batch in batches {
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

/// Checks the record batch and dictionary blocks a feather file's footer lists lie inside the
/// file, before the Arrow reader allocates and seeks by them (it trusts them: a negative
/// length panicked, a huge one would allocate that much).
fn check_blocks(bytes: &[u8]) -> std::result::Result<(), String> {
    const MAGIC: &[u8] = b"ARROW1";
    let n = bytes.len();
    if n < 2 * MAGIC.len() + 6 || &bytes[..6] != MAGIC || &bytes[n - 6..] != MAGIC {
        return Err("not an Arrow IPC (feather v2) file".into());
    }
    let footer_len = i32::from_le_bytes(bytes[n - 10..n - 6].try_into().expect("4 bytes"));
    let footer_start = usize::try_from(footer_len)
        .ok()
        .and_then(|len| (n - 10).checked_sub(len))
        .filter(|&start| start >= 8)
        .ok_or_else(|| format!("footer length {footer_len} does not fit the file"))?;
    let footer = arrow_ipc::root_as_footer(&bytes[footer_start..n - 10])
        .map_err(|e| format!("bad footer: {e}"))?;
    let blocks = footer
        .recordBatches()
        .into_iter()
        .flatten()
        .chain(footer.dictionaries().into_iter().flatten());
    for b in blocks {
        let end = u64::try_from(b.offset()).ok().and_then(|o| {
            let meta = u64::try_from(b.metaDataLength()).ok()?;
            let body = u64::try_from(b.bodyLength()).ok()?;
            o.checked_add(meta)?.checked_add(body)
        });
        if end.is_none_or(|e| e > footer_start as u64) {
            return Err(format!(
                "a block (offset {}, metadata {}, body {}) lies outside the file",
                b.offset(),
                b.metaDataLength(),
                b.bodyLength()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_footer_block_outside_the_file_is_an_error_not_a_panic() {
        // A mutation of a real feather file (fuzz/regressions/dataset_av2_poses) whose footer
        // lists a block the Arrow reader unwrapped into a panic.
        let input =
            include_bytes!("../../../fuzz/regressions/dataset_av2_poses/negative-block-length");
        let e = parse_poses_feather(Path::new("x.feather"), input)
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.feather"), "{e}");
        assert!(check_blocks(input).is_err());
        // The reader itself, unguarded and unchecked, still panics on it.
        let raw = std::panic::catch_unwind(|| {
            arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(&input[..]), None)
                .map(|r| r.count())
        });
        assert!(
            raw.is_err(),
            "arrow-ipc no longer panics here: the guard may be revisited"
        );
    }

    #[test]
    fn yaw_of_a_rotation_about_z() {
        let half = 0.3f64;
        assert!((yaw_of_quaternion(half.cos(), 0.0, 0.0, half.sin()) - 0.6).abs() < 1e-12);
        assert_eq!(yaw_of_quaternion(1.0, 0.0, 0.0, 0.0), 0.0);
    }
}
