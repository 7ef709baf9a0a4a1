//! The footprint of a compact update (DESIGN.md "Compact uploads", format 2): a few poses of
//! the frames it fuses, quantized, whose windows tell the decoder where the drive saw. It is
//! side information for the context model only ([`crate::compact_code`]): it changes what the
//! indices cost, never what they are.

use crate::{window_reach, CoreError, Pose2, TileKey, TILE_PLANE};

/// Most poses in a footprint.
pub const MAX_FOOTPRINT_POSES: usize = 256;
/// Bytes of the first pose (`x_dm: i32, y_dm: i32, yaw_mrad: i16`).
const FIRST_BYTES: usize = 10;
/// Bytes of each later pose, as differences from the one before (`i16` each).
const DELTA_BYTES: usize = 6;

/// A pose quantized to 0.1 m and 1 mrad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FootprintPose {
    /// x in decimetres.
    pub x_dm: i32,
    /// y in decimetres.
    pub y_dm: i32,
    /// Yaw in milliradians.
    pub yaw_mrad: i16,
}

impl FootprintPose {
    /// `pose` rounded to the grid; `None` when a component does not fit.
    pub fn quantize(pose: &Pose2) -> Option<Self> {
        let fits = |v: f64, max: f64| (v.abs() <= max).then_some(v);
        Some(Self {
            x_dm: fits((pose.x_m * 10.0).round(), f64::from(i32::MAX))? as i32,
            y_dm: fits((pose.y_m * 10.0).round(), f64::from(i32::MAX))? as i32,
            yaw_mrad: fits((pose.yaw_rad * 1000.0).round(), f64::from(i16::MAX))? as i16,
        })
    }

    /// The pose it stands for: `x_dm / 10` m, `y_dm / 10` m, `yaw_mrad / 1000` rad (refused
    /// outside [`Pose2`]'s bounds).
    pub fn pose(&self) -> Result<Pose2, CoreError> {
        Pose2::new(
            f64::from(self.x_dm) / 10.0,
            f64::from(self.y_dm) / 10.0,
            f64::from(self.yaw_mrad) / 1000.0,
        )
    }

    /// The difference from `prev`, when each component fits an `i16`.
    fn delta(&self, prev: &Self) -> Option<[i16; 3]> {
        Some([
            i16::try_from(i64::from(self.x_dm) - i64::from(prev.x_dm)).ok()?,
            i16::try_from(i64::from(self.y_dm) - i64::from(prev.y_dm)).ok()?,
            i16::try_from(i32::from(self.yaw_mrad) - i32::from(prev.yaw_mrad)).ok()?,
        ])
    }

    /// Whether `next` can follow this pose in a footprint (its difference fits).
    pub fn can_precede(&self, next: &Self) -> bool {
        next.delta(self).is_some()
    }
}

/// Writes `poses` (at most [`MAX_FOOTPRINT_POSES`], each [`FootprintPose::can_precede`] the
/// next): `count: u16`, the first pose, then the differences.
pub(crate) fn write(poses: &[FootprintPose], out: &mut Vec<u8>) {
    debug_assert!(poses.len() <= MAX_FOOTPRINT_POSES);
    out.extend_from_slice(&(poses.len() as u16).to_le_bytes());
    let Some(first) = poses.first() else {
        return;
    };
    out.extend_from_slice(&first.x_dm.to_le_bytes());
    out.extend_from_slice(&first.y_dm.to_le_bytes());
    out.extend_from_slice(&first.yaw_mrad.to_le_bytes());
    for w in poses.windows(2) {
        let d = w[1]
            .delta(&w[0])
            .expect("footprint poses follow one another");
        for v in d {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// Reads a footprint from the start of `body`; the poses and the bytes read.
pub(crate) fn read(body: &[u8]) -> Result<(Vec<FootprintPose>, usize), CoreError> {
    let bad = |what: String| CoreError::InvalidCompact(format!("footprint: {what}"));
    let short = || bad("cut short".into());
    let count = usize::from(u16::from_le_bytes(
        body.get(..2)
            .ok_or_else(short)?
            .try_into()
            .expect("2 bytes"),
    ));
    if count > MAX_FOOTPRINT_POSES {
        return Err(bad(format!("{count} poses; at most {MAX_FOOTPRINT_POSES}")));
    }
    if count == 0 {
        return Ok((Vec::new(), 2));
    }
    let len = 2 + FIRST_BYTES + (count - 1) * DELTA_BYTES;
    let b = body.get(2..len).ok_or_else(short)?;
    let i32_at = |at: usize| i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
    let i16_at = |at: usize| i16::from_le_bytes([b[at], b[at + 1]]);
    let mut poses = vec![FootprintPose {
        x_dm: i32_at(0),
        y_dm: i32_at(4),
        yaw_mrad: i16_at(8),
    }];
    for n in 1..count {
        let at = FIRST_BYTES + (n - 1) * DELTA_BYTES;
        let prev = poses[n - 1];
        let next = FootprintPose {
            x_dm: prev
                .x_dm
                .checked_add(i32::from(i16_at(at)))
                .ok_or_else(|| bad(format!("pose {n} leaves the i32 range")))?,
            y_dm: prev
                .y_dm
                .checked_add(i32::from(i16_at(at + 2)))
                .ok_or_else(|| bad(format!("pose {n} leaves the i32 range")))?,
            yaw_mrad: prev
                .yaw_mrad
                .checked_add(i16_at(at + 4))
                .ok_or_else(|| bad(format!("pose {n} leaves the i16 range")))?,
        };
        poses.push(next);
    }
    for (n, p) in poses.iter().enumerate() {
        p.pose().map_err(|e| bad(format!("pose {n}: {e}")))?;
    }
    Ok((poses, len))
}

/// The pixels of tile `key` that some pose's window reaches (DESIGN.md's inverse mapping),
/// `[256, 256]`, 1 where reached.
pub(crate) fn mask(poses: &[FootprintPose], key: TileKey) -> Vec<u8> {
    let mut out = vec![0u8; TILE_PLANE];
    if poses.is_empty() {
        return out;
    }
    for p in poses {
        let pose = p.pose().expect("footprint poses were checked");
        window_reach(key, &pose, |pixel| out[pixel] = 1);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{visit_window, LocalRaster};

    #[test]
    fn poses_round_trip_and_bad_footprints_are_refused() {
        let poses: Vec<FootprintPose> = (0..20)
            .map(|n| {
                let pose =
                    Pose2::new(-1234.56 + 5.1 * n as f64, 88.0 - 0.7 * n as f64, 3.1).unwrap();
                FootprintPose::quantize(&pose).unwrap()
            })
            .collect();
        assert_eq!(poses[1].x_dm - poses[0].x_dm, 51);
        assert_eq!(poses[0].yaw_mrad, 3100);
        let mut body = Vec::new();
        write(&poses, &mut body);
        assert_eq!(body.len(), 2 + FIRST_BYTES + 19 * DELTA_BYTES);
        let (back, used) = read(&[&body[..], b"rest"].concat()).unwrap();
        assert_eq!((back, used), (poses.clone(), body.len()));
        assert_eq!(read(&[0, 0]).unwrap(), (Vec::new(), 2));
        // Too many poses, cut short, a yaw past Pose2's bound, a difference overflowing i32.
        let mut many = body.clone();
        many[..2].copy_from_slice(&257u16.to_le_bytes());
        let mut spun = body.clone();
        spun[10..12].copy_from_slice(&i16::MAX.to_le_bytes());
        let far = [
            &1u16.to_le_bytes()[..],
            &i32::MAX.to_le_bytes(),
            &0i32.to_le_bytes(),
            &0i16.to_le_bytes(),
        ]
        .concat();
        let mut overflow = far.clone();
        overflow[..2].copy_from_slice(&2u16.to_le_bytes());
        overflow.extend_from_slice(&[0xff, 0x7f, 0, 0, 0, 0]);
        for (b, want) in [
            (many, "257 poses"),
            (body[..body.len() - 1].to_vec(), "cut short"),
            (vec![5], "cut short"),
            (spun, "pose 0"),
            (far, "pose 0"),
            (overflow, "i32 range"),
        ] {
            let e = read(&b).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
        // A pose that cannot follow another is reported before writing.
        let a = FootprintPose {
            x_dm: 0,
            y_dm: 0,
            yaw_mrad: 0,
        };
        let b = FootprintPose {
            x_dm: 40_000,
            y_dm: 0,
            yaw_mrad: 0,
        };
        assert!(!a.can_precede(&b) && a.can_precede(&FootprintPose { x_dm: 30_000, ..a }));
    }

    #[test]
    fn the_mask_is_what_the_windows_reach() {
        let pose = Pose2::new(10.0, 20.0, 0.4).unwrap();
        let q = FootprintPose::quantize(&pose).unwrap();
        // The tile the window reaches most.
        let (key, m) = crate::footprint_tiles(&q.pose().unwrap())
            .into_iter()
            .map(|key| (key, mask(&[q], key)))
            .max_by_key(|(_, m)| m.iter().filter(|&&v| v == 1).count())
            .unwrap();
        let mut reached = 0;
        let ones = {
            let mut r = LocalRaster::zeros();
            for row in 0..crate::LOCAL_ROWS {
                for col in 0..crate::LOCAL_COLS {
                    r.set(0, row, col, 1);
                }
            }
            r.pixel_masks()
        };
        visit_window(key, &q.pose().unwrap(), &ones, |n, seen| {
            if n < TILE_PLANE {
                assert!(seen && m[n] == 1);
                reached += 1;
            }
        });
        assert!(reached > 1000);
        assert_eq!(m.iter().filter(|&&v| v == 1).count(), reached);
        assert!(mask(&[], key).iter().all(|&v| v == 0));
    }
}
