//! World changes for stale-map replays (`hrmap replay --change SPEC --change-after-pass K
//! --passes N`): the ground truth the vehicles see from pass K + 1 on, and the changed area
//! whose IoU measures recovery.
//!
//! SPEC (repeatable `--change`):
//! - `shift:CLASS:METRES`: every element of CLASS moves sideways by METRES (to the left of
//!   its first-to-last direction; negative: to the right), e.g. `shift:divider:3.5` (a lane).
//! - `remove:CLASS`: every element of CLASS disappears.
//! - `add:ped_crossing`: a crossing appears across the road in the middle of the first
//!   trajectory: 4 m along the heading by 12 m across, centred on that pose.

use std::str::FromStr;

use hrmap_core::{
    ElementClass, MapFrameElement, Pose2, CHANNELS, LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, RES_M,
};

use super::regions::Region;
use crate::error::{CliError, Result};

/// One change of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Change {
    /// Every element of the class moves sideways by this many metres.
    Shift(ElementClass, f64),
    /// Every element of the class disappears.
    Remove(ElementClass),
    /// A crossing appears across the road in the middle of the first trajectory.
    AddCrossing,
}

impl FromStr for Change {
    type Err = CliError;

    fn from_str(spec: &str) -> Result<Self> {
        let bad = |why: &str| {
            CliError::Config(format!(
                "--change {spec}: {why} (shift:CLASS:METRES, remove:CLASS or add:ped_crossing)"
            ))
        };
        let class = |name: &str| {
            ElementClass::from_name(name)
                .map_err(|_| bad("CLASS is divider, ped_crossing or boundary"))
        };
        let parts: Vec<&str> = spec.split(':').collect();
        match parts.as_slice() {
            ["shift", c, m] => {
                let metres: f64 = m.parse().map_err(|_| bad("METRES is a number"))?;
                if !metres.is_finite() || metres == 0.0 || metres.abs() > 100.0 {
                    return Err(bad("METRES is a non-zero distance within 100 m"));
                }
                Ok(Self::Shift(class(c)?, metres))
            }
            ["remove", c] => Ok(Self::Remove(class(c)?)),
            ["add", "ped_crossing"] => Ok(Self::AddCrossing),
            _ => Err(bad("unknown change")),
        }
    }
}

/// The world after `changes`, applied in order to `elements`; `route` is the first
/// trajectory's poses. Fails when a change has nothing to change.
pub fn changed_world(
    elements: &[MapFrameElement],
    changes: &[Change],
    route: &[Pose2],
) -> Result<Vec<MapFrameElement>> {
    let mut world = elements.to_vec();
    for change in changes {
        let nothing = |class: ElementClass| {
            CliError::Config(format!(
                "--change {change:?}: the scene has no {} to change",
                class.name()
            ))
        };
        match *change {
            Change::Shift(class, metres) => {
                let mut any = false;
                for e in world.iter_mut().filter(|e| e.class == class) {
                    let (first, last) =
                        (e.points_map_m[0], e.points_map_m[e.points_map_m.len() - 1]);
                    let (dx, dy) = (last[0] - first[0], last[1] - first[1]);
                    let len = dx.hypot(dy);
                    if len == 0.0 {
                        continue;
                    }
                    // The left normal of the element's direction.
                    let (nx, ny) = (-dy / len * metres, dx / len * metres);
                    for p in &mut e.points_map_m {
                        p[0] += nx;
                        p[1] += ny;
                    }
                    any = true;
                }
                if !any {
                    return Err(nothing(class));
                }
            }
            Change::Remove(class) => {
                let before = world.len();
                world.retain(|e| e.class != class);
                if world.len() == before {
                    return Err(nothing(class));
                }
            }
            Change::AddCrossing => {
                let p = route.get(route.len() / 2).ok_or_else(|| {
                    CliError::Config("--change add:ped_crossing: the trajectory is empty".into())
                })?;
                let (s, c) = p.yaw_rad.sin_cos();
                // Corners at (+-2 m along, +-6 m across) in the ego frame of the pose.
                let corner = |a: f64, b: f64| [p.x_m + c * a - s * b, p.y_m + s * a + c * b];
                world.push(MapFrameElement {
                    class: ElementClass::PedCrossing,
                    points_map_m: vec![
                        corner(2.0, 6.0),
                        corner(-2.0, 6.0),
                        corner(-2.0, -6.0),
                        corner(2.0, -6.0),
                    ],
                });
            }
        }
    }
    Ok(world)
}

/// How far the changed area extends beyond the pixels whose GT changed, pixels (0.9 m).
pub const CHANGED_MARGIN_PX: i64 = 3;

/// The changed area of a region: covered pixels within [`CHANGED_MARGIN_PX`] of a pixel whose
/// GT differs between `before` and `after` (`[3, H, W]` each) in some channel.
pub fn changed_area(region: &Region, after: &[u8]) -> Vec<bool> {
    let (w, h) = (region.width as i64, region.height as i64);
    let plane = (w * h) as usize;
    let differs: Vec<bool> = (0..plane)
        .map(|i| (0..CHANNELS).any(|k| region.gt[k * plane + i] != after[k * plane + i]))
        .collect();
    let mut out = vec![false; plane];
    for j in 0..h {
        for i in 0..w {
            if !differs[(j * w + i) as usize] {
                continue;
            }
            for jj in (j - CHANGED_MARGIN_PX).max(0)..=(j + CHANGED_MARGIN_PX).min(h - 1) {
                for ii in (i - CHANGED_MARGIN_PX).max(0)..=(i + CHANGED_MARGIN_PX).min(w - 1) {
                    out[(jj * w + ii) as usize] = true;
                }
            }
        }
    }
    for (o, &c) in out.iter_mut().zip(&region.covered) {
        *o &= c;
    }
    out
}

/// [`changed_area`] of each region against `after` (the other world's GT per region); None
/// when every region's is empty (the other world differs nowhere the vehicles see).
pub fn changed_areas(regions: &[Region], after: &[Vec<u8>]) -> Option<Vec<Vec<bool>>> {
    let areas: Vec<Vec<bool>> = regions
        .iter()
        .zip(after)
        .map(|(r, gt)| changed_area(r, gt))
        .collect();
    areas.iter().flatten().any(|&c| c).then_some(areas)
}

/// The map-frame centres of the changed area's pixels (`areas` by region, as
/// [`changed_area`] makes them).
pub fn changed_centres(regions: &[Region], areas: &[Vec<bool>]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for (r, area) in regions.iter().zip(areas) {
        let w = r.width as usize;
        for (n, _) in area.iter().enumerate().filter(|(_, &c)| c) {
            let (i, j) = (r.i0 + (n % w) as i64, r.j0 + (n / w) as i64);
            out.push(((i as f64 + 0.5) * RES_M, (j as f64 + 0.5) * RES_M));
        }
    }
    out
}

/// Whether a drive through `poses` sees the changed area: some pose's local window (60 m by
/// 30 m about the ego, DESIGN.md) holds one of `centres`. A vehicle whose drive in a pass does
/// is one traversal of the changed road.
pub fn sees_change<'a>(poses: impl IntoIterator<Item = &'a Pose2>, centres: &[(f64, f64)]) -> bool {
    poses
        .into_iter()
        .any(|p| centres.iter().any(|&(x, y)| window_holds(p, x, y)))
}

/// Whether the local window at `p` (60 m by 30 m about the ego, DESIGN.md) holds the map-frame
/// point `(x, y)`.
pub fn window_holds(p: &Pose2, x: f64, y: f64) -> bool {
    let reach = LOCAL_HALF_LENGTH_M.hypot(LOCAL_HALF_WIDTH_M);
    if (x - p.x_m).abs() > reach || (y - p.y_m).abs() > reach {
        return false;
    }
    let (ex, ey) = p.map_to_ego(x, y);
    ex.abs() < LOCAL_HALF_LENGTH_M && ey.abs() < LOCAL_HALF_WIDTH_M
}

/// The passes after the change until the changed area's IoU is back within `tolerance` of
/// its level before the change: the first `p >= 1` with `after[p - 1] >= before - tolerance`
/// (None if never).
pub fn recovery_passes(before: f64, after: &[f64], tolerance: f64) -> Option<usize> {
    after
        .iter()
        .position(|&iou| iou >= before - tolerance)
        .map(|p| p + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drive_sees_the_change_only_within_its_window() {
        // One changed pixel at global (100, 0): centre (30.15, 0.15) m.
        let region = Region {
            i0: 90,
            j0: -5,
            width: 20,
            height: 10,
            gt: vec![0; 3 * 200],
            covered: vec![true; 200],
        };
        let mut area = vec![false; 200];
        area[5 * 20 + 10] = true;
        let centres = changed_centres(&[region], &[area]);
        assert_eq!(centres.len(), 1);
        assert!((centres[0].0 - 30.15).abs() < 1e-9 && (centres[0].1 - 0.15).abs() < 1e-9);
        let at = |x: f64, y: f64, yaw: f64| Pose2::new(x, y, yaw).unwrap();
        // 29.85 m ahead: inside; behind by 31 m, or 20 m to the side: outside.
        assert!(sees_change([&at(0.3, 0.0, 0.0)], &centres));
        assert!(!sees_change([&at(61.15, 0.0, 0.0)], &centres));
        assert!(!sees_change([&at(30.15, 20.0, 0.0)], &centres));
        // Turned a quarter: the 20 m to the side is now ahead.
        assert!(sees_change(
            [&at(30.15, 20.0, -std::f64::consts::FRAC_PI_2)],
            &centres
        ));
        // Any pose of the drive will do; none, none.
        assert!(sees_change(
            [&at(500.0, 0.0, 0.0), &at(10.0, 0.0, 0.0)],
            &centres
        ));
        assert!(!sees_change(std::iter::empty::<&Pose2>(), &centres));
    }

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!(
            "shift:divider:3.5".parse::<Change>().unwrap(),
            Change::Shift(ElementClass::Divider, 3.5)
        );
        assert_eq!(
            "remove:boundary".parse::<Change>().unwrap(),
            Change::Remove(ElementClass::Boundary)
        );
        assert_eq!(
            "add:ped_crossing".parse::<Change>().unwrap(),
            Change::AddCrossing
        );
        for (bad, why) in [
            ("shift:lane:3", "CLASS"),
            ("shift:divider:x", "METRES"),
            ("shift:divider:0", "non-zero"),
            ("shift:divider:inf", "non-zero"),
            ("add:divider", "unknown"),
            ("", "unknown"),
        ] {
            let e = bad.parse::<Change>().unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn changes_move_remove_and_add() {
        let divider = MapFrameElement {
            class: ElementClass::Divider,
            points_map_m: vec![[0.0, 0.0], [10.0, 0.0]],
        };
        let route = [Pose2::new(5.0, 0.0, 0.0).unwrap()];
        let moved = changed_world(
            std::slice::from_ref(&divider),
            &[Change::Shift(ElementClass::Divider, 3.5)],
            &route,
        )
        .unwrap();
        assert_eq!(moved[0].points_map_m, vec![[0.0, 3.5], [10.0, 3.5]]);
        let e = changed_world(
            std::slice::from_ref(&divider),
            &[Change::Remove(ElementClass::Boundary)],
            &route,
        )
        .unwrap_err();
        assert!(e.to_string().contains("no boundary"), "{e}");
        let added = changed_world(&[], &[Change::AddCrossing], &route).unwrap();
        assert_eq!(added.len(), 1);
        let xs: Vec<f64> = added[0].points_map_m.iter().map(|p| p[0]).collect();
        let ys: Vec<f64> = added[0].points_map_m.iter().map(|p| p[1]).collect();
        // 4 m along x (heading 0), 12 m across.
        assert!((xs.iter().cloned().fold(f64::MIN, f64::max) - 7.0).abs() < 1e-9);
        assert!((ys.iter().cloned().fold(f64::MIN, f64::max) - 6.0).abs() < 1e-9);
    }

    #[test]
    fn recovery_counts_passes_after_the_change() {
        assert_eq!(recovery_passes(0.9, &[0.2, 0.5, 0.89], 0.02), Some(3));
        assert_eq!(recovery_passes(0.9, &[0.95], 0.02), Some(1));
        assert_eq!(recovery_passes(0.9, &[0.2, 0.5], 0.02), None);
        assert_eq!(recovery_passes(0.9, &[], 0.02), None);
    }
}
