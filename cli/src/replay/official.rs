//! The official HRMapNet map update next to HRMap's `hrmapnet` policy on the same uploads
//! (`hrmap compare-official`). The official `GlobalMap.update_map` (fuse method `prob`, its
//! evaluation mode) maps each of the window's 200 x 100 local cell centres forward into the
//! global grid in f32 (`floor((g - min) / 0.3)`), reads every target's old value, fuses
//! (`max(100 + 30 m, old) - (m ? 0 : 1)`, clamped to `[2, 240]`) and writes them back in cell
//! order, so where two cells land on one pixel the last one wins, and pixels between rotated
//! cell centres get no update (holes). HRMap maps every global pixel back to the one local
//! cell holding its centre (DESIGN.md "Update"). Here the official grid's origin is put on
//! HRMap's (min = 0), so both index the same pixels and only the mapping differs.

use std::collections::{HashMap, HashSet};

use hrmap_core::{
    footprint_tiles, window_reach, LocalRaster, Policy, Pose2, Rasterizer, TileMap, CHANNELS,
    DEFAULT_HALF_WIDTH_M, LOCAL_COLS, LOCAL_ROWS, TILE_PX,
};
use serde::Serialize;

use super::oracle::OraclePerception;
use super::source::ReplaySource;
use crate::error::{CliError, Result};

/// The official rule's values: initial 100, `[2, 240]`.
const INITIAL: u8 = 100;

/// A sparse global grid updated by the official rule.
#[derive(Default)]
pub struct OfficialMap {
    cells: HashMap<(i64, i64), [u8; CHANNELS]>,
}

impl OfficialMap {
    /// An empty map (every pixel at 100).
    pub fn new() -> Self {
        Self::default()
    }

    /// The global pixel each local cell `(r, c)` lands on, row-major, as the official code
    /// computes it (f32, floor indexing, grid origin 0).
    pub fn targets(pose: &Pose2) -> Vec<(i64, i64)> {
        let (s, c) = (pose.yaw_rad as f32).sin_cos();
        let (tx, ty) = (pose.x_m as f32, pose.y_m as f32);
        let res = 0.3f32;
        let mut out = Vec::with_capacity(LOCAL_ROWS * LOCAL_COLS);
        for r in 0..LOCAL_ROWS {
            // The official linspace of cell centres, front row first here.
            let x = 30.0f32 - (r as f32 + 0.5) * res;
            for col in 0..LOCAL_COLS {
                let y = 15.0f32 - (col as f32 + 0.5) * res;
                let gx = c * x - s * y + tx;
                let gy = s * x + c * y + ty;
                out.push(((gx / res).floor() as i64, (gy / res).floor() as i64));
            }
        }
        out
    }

    /// One upload: every local cell fused into its target from the value before the upload,
    /// written in cell order (the last of several cells on one pixel wins).
    pub fn apply(&mut self, pose: &Pose2, raster: &LocalRaster) {
        let targets = Self::targets(pose);
        let fused: Vec<[u8; CHANNELS]> = targets
            .iter()
            .enumerate()
            .map(|(n, t)| {
                let old = self.cells.get(t).copied().unwrap_or([INITIAL; CHANNELS]);
                let (r, c) = (n / LOCAL_COLS, n % LOCAL_COLS);
                std::array::from_fn(|k| {
                    let hit = raster.get(k, r, c) != 0;
                    let v = if hit {
                        i32::from(old[k]).max(130)
                    } else {
                        i32::from(old[k]).max(100) - 1
                    };
                    v.clamp(2, 240) as u8
                })
            })
            .collect();
        for (t, v) in targets.into_iter().zip(fused) {
            self.cells.insert(t, v);
        }
    }

    /// Channel `k` of pixel `(i, j)`.
    pub fn value(&self, k: usize, i: i64, j: i64) -> u8 {
        self.cells.get(&(i, j)).map_or(INITIAL, |v| v[k])
    }
}

/// How the two maps compare over the pixels the windows cover.
#[derive(Debug, Clone, Serialize)]
pub struct OfficialComparison {
    /// What was replayed.
    pub source: String,
    /// Uploads applied to both.
    pub uploads: usize,
    /// Pixels whose centre some window covered.
    pub covered_pixels: u64,
    /// Of their values (pixels x 3 channels), the fraction equal in both maps.
    pub equal_fraction: f64,
    /// Covered pixels the official rule never wrote (its holes).
    pub never_written: u64,
    /// Per class: IoU of the two maps' priors (`v > 124`), and each map's IoU with the GT.
    pub prior_iou: Vec<ClassAgreement>,
    /// Per upload on average: local cells that landed on a pixel another cell of the same
    /// upload also landed on (and so were overwritten or overwrote).
    pub colliding_cells_per_upload: f64,
    /// Per upload on average: pixels inside the window no local cell landed on.
    pub holes_per_upload: f64,
}

/// One class of [`OfficialComparison::prior_iou`].
#[derive(Debug, Clone, Serialize)]
pub struct ClassAgreement {
    /// The class.
    pub class: String,
    /// IoU of the two maps' priors.
    pub between_maps: f64,
    /// HRMap's prior against the GT.
    pub hrmap_vs_gt: f64,
    /// The official prior against the GT.
    pub official_vs_gt: f64,
}

fn iou(inter: u64, union: u64) -> f64 {
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Drives each trajectory of `source` once (10 Hz, oracle perception, the client's
/// rasterizer), applies every frame to an `hrmapnet` [`TileMap`] and to an [`OfficialMap`],
/// and compares them.
pub fn compare_official(
    source: &ReplaySource,
    frame_interval_ns: i64,
) -> Result<OfficialComparison> {
    let oracle = OraclePerception::new(source.elements.clone());
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M)?;
    let policy = Policy::hrmapnet();
    let mut hrmap = TileMap::new(policy);
    let mut official = OfficialMap::new();
    let mut raster = LocalRaster::zeros();
    let mut poses = Vec::new();
    let mut trajectory_poses = Vec::new();
    let (mut collisions, mut holes) = (0u64, 0u64);
    for t in &source.trajectories {
        let t = t.subsampled(frame_interval_ns);
        trajectory_poses.push(t.poses.iter().map(|p| p.pose).collect::<Vec<_>>());
        for p in t.poses {
            let elements: Vec<_> = oracle
                .elements_at(&p.pose)
                .into_iter()
                .filter(|e| e.validate().is_ok())
                .collect();
            rasterizer.rasterize_into(&elements, &mut raster)?;
            hrmap.apply_upload(&p.pose, &raster.pixel_masks(), poses.len() as u64 + 1);
            official.apply(&p.pose, &raster);
            let targets = OfficialMap::targets(&p.pose);
            let distinct: HashSet<(i64, i64)> = targets.iter().copied().collect();
            collisions += (targets.len() - distinct.len()) as u64;
            holes += window_pixels(&p.pose)
                .filter(|ij| !distinct.contains(ij))
                .count() as u64;
            poses.push(p.pose);
        }
    }
    if poses.is_empty() {
        return Err(CliError::Config("no trajectory has a pose".into()));
    }
    // The trajectories' regions (their GT and the pixels their windows cover).
    let regions = super::regions::regions(&trajectory_poses, &source.elements)?;
    let s_th = policy.params.s_th;
    let (mut equal, mut values, mut never) = (0u64, 0u64, 0u64);
    let mut counts = [[0u64; 6]; CHANNELS];
    for region in &regions {
        let (w, h) = (i64::from(region.width), i64::from(region.height));
        let plane = (w * h) as usize;
        for jj in 0..h {
            for ii in 0..w {
                let n = (jj * w + ii) as usize;
                if !region.covered[n] {
                    continue;
                }
                let (i, j) = (region.i0 + ii, region.j0 + jj);
                never += u64::from(!official.cells.contains_key(&(i, j)));
                for (k, c) in counts.iter_mut().enumerate() {
                    let (a, b) = (hrmap.value(k, i, j), official.value(k, i, j));
                    equal += u64::from(a == b);
                    values += 1;
                    let (pa, pb, g) = (a > s_th, b > s_th, region.gt[k * plane + n] == 1);
                    c[0] += u64::from(pa && pb);
                    c[1] += u64::from(pa || pb);
                    c[2] += u64::from(pa && g);
                    c[3] += u64::from(pa || g);
                    c[4] += u64::from(pb && g);
                    c[5] += u64::from(pb || g);
                }
            }
        }
    }
    let uploads = poses.len();
    Ok(OfficialComparison {
        source: source.description.clone(),
        uploads,
        covered_pixels: values / CHANNELS as u64,
        equal_fraction: equal as f64 / values.max(1) as f64,
        never_written: never,
        prior_iou: hrmap_core::CHANNEL_NAMES
            .iter()
            .zip(counts)
            .map(|(name, c)| ClassAgreement {
                class: (*name).to_owned(),
                between_maps: iou(c[0], c[1]),
                hrmap_vs_gt: iou(c[2], c[3]),
                official_vs_gt: iou(c[4], c[5]),
            })
            .collect(),
        colliding_cells_per_upload: collisions as f64 / uploads as f64,
        holes_per_upload: holes as f64 / uploads as f64,
    })
}

/// The global pixels HRMap's rule updates for a window at `pose` (centre inside), through the
/// core's own walk of the window's pixels.
fn window_pixels(pose: &Pose2) -> impl Iterator<Item = (i64, i64)> {
    let mut cells = Vec::new();
    for key in footprint_tiles(pose) {
        window_reach(key, pose, |pixel| {
            let (il, jl) = (pixel % TILE_PX as usize, pixel / TILE_PX as usize);
            cells.push((key.i0() + il as i64, key.j0() + jl as i64));
        });
    }
    cells.into_iter()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_axis_aligned_window_lands_one_cell_per_pixel_and_a_rotated_one_leaves_holes() {
        // Axis-aligned, cell centres on pixel centres: a one-to-one mapping, no holes.
        let straight = Pose2::new(30.0, 15.0, 0.0).unwrap();
        let t = OfficialMap::targets(&straight);
        let distinct: HashSet<_> = t.iter().copied().collect();
        assert_eq!(distinct.len(), LOCAL_ROWS * LOCAL_COLS);
        assert_eq!(
            window_pixels(&straight)
                .filter(|p| !distinct.contains(p))
                .count(),
            0
        );
        // At 30 degrees the cells' footprint is the same area, but some pixels get two
        // cells and others none.
        let rotated = Pose2::new(30.0, 15.0, 0.52).unwrap();
        let t = OfficialMap::targets(&rotated);
        let distinct: HashSet<_> = t.iter().copied().collect();
        assert!(distinct.len() < LOCAL_ROWS * LOCAL_COLS);
        let holes = window_pixels(&rotated)
            .filter(|p| !distinct.contains(p))
            .count();
        assert!(holes > 100, "{holes}");
    }

    #[test]
    fn the_official_fusion_is_the_hrmapnet_rule_where_cells_meet_pixels_one_to_one() {
        let pose = Pose2::new(30.0, 15.0, 0.0).unwrap();
        let mut raster = LocalRaster::zeros();
        for r in 0..LOCAL_ROWS {
            raster.set(0, r, 40, 1);
            raster.set(2, r, (r / 3) % LOCAL_COLS, 1);
        }
        let mut official = OfficialMap::new();
        let mut hrmap = TileMap::new(Policy::hrmapnet());
        for n in 0..5 {
            official.apply(&pose, &raster);
            hrmap.apply_upload(&pose, &raster.pixel_masks(), n + 1);
        }
        let mut checked = 0;
        for (i, j) in window_pixels(&pose) {
            for k in 0..CHANNELS {
                assert_eq!(
                    official.value(k, i, j),
                    hrmap.value(k, i, j),
                    "({i}, {j}) {k}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, LOCAL_ROWS * LOCAL_COLS * CHANNELS);
    }
}
