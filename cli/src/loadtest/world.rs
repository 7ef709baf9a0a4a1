//! The load test's world: a generated street grid (streets every `block_m` both ways, each
//! with a centre divider, two road boundaries broken at the junctions, and a pedestrian
//! crossing on every approach to a junction), routes of vehicles driving it (right lane,
//! 1 m a frame, a random turn at every junction), and the uploads they would send: the
//! window at each pose rasterized with the client's rule, bit-packed and zstd-compressed, so
//! payload sizes are those of real uploads.

use std::sync::Arc;

use hrmap_client::connection::Bytes;
use hrmap_core::{
    clip_to_window, ElementClass, LocalRaster, MapFrameElement, Pose2, Rasterizer,
    DEFAULT_HALF_WIDTH_M,
};
use rand::Rng as _;

use crate::error::{CliError, Result};
use crate::replay::{seeded, OraclePerception, Rng};

/// Half the road's width, metres (two lanes of 3.5 m each way of the divider).
const ROAD_HALF_WIDTH_M: f64 = 7.0;
/// Distance of the lane's centre from the divider, metres.
const LANE_OFFSET_M: f64 = 1.75;
/// Metres driven between two uploads (10 m/s at 10 Hz).
const STEP_M: f64 = 1.0;

/// A square street grid with its GT elements.
pub struct StreetGrid {
    /// Side of the square, metres (the grid spans `[0, area_m]` on both axes).
    pub area_m: f64,
    /// Distance between parallel streets, metres.
    pub block_m: f64,
    /// Streets each way (`area_m / block_m + 1`).
    streets: usize,
    oracle: OraclePerception,
    /// The GT elements, map frame.
    pub elements: Arc<Vec<MapFrameElement>>,
}

impl StreetGrid {
    /// A grid over `area_m` x `area_m` with streets every `block_m` (at least two each way).
    pub fn new(area_m: f64, block_m: f64) -> Result<Self> {
        if !(area_m.is_finite() && block_m.is_finite() && block_m >= 40.0 && area_m >= block_m) {
            return Err(CliError::Config(format!(
                "the street grid needs a block of at least 40 m and an area of at least one block \
                 (area {area_m} m, block {block_m} m)"
            )));
        }
        let streets = (area_m / block_m).floor() as usize + 1;
        let at = |k: usize| k as f64 * block_m;
        let end = at(streets - 1);
        let mut elements = Vec::new();
        for k in 0..streets {
            let s = at(k);
            for horizontal in [true, false] {
                // (along, across) -> map point.
                let p = |along: f64, across: f64| {
                    if horizontal {
                        [along, across]
                    } else {
                        [across, along]
                    }
                };
                elements.push(MapFrameElement::new(
                    ElementClass::Divider,
                    vec![p(0.0, s), p(end, s)],
                ));
                for j in 0..streets - 1 {
                    let (a, b) = (at(j) + ROAD_HALF_WIDTH_M, at(j + 1) - ROAD_HALF_WIDTH_M);
                    for side in [-1.0, 1.0] {
                        let y = s + side * ROAD_HALF_WIDTH_M;
                        elements.push(MapFrameElement::new(
                            ElementClass::Boundary,
                            vec![p(a, y), p(b, y)],
                        ));
                    }
                    // A crossing on each approach, 4 m wide, 2 m before the junction box.
                    for (c0, c1) in [(a + 2.0, a + 6.0), (b - 6.0, b - 2.0)] {
                        let (lo, hi) = (s - ROAD_HALF_WIDTH_M, s + ROAD_HALF_WIDTH_M);
                        elements.push(MapFrameElement::new(
                            ElementClass::PedCrossing,
                            vec![p(c0, lo), p(c1, lo), p(c1, hi), p(c0, hi)],
                        ));
                    }
                }
            }
        }
        let elements = Arc::new(elements);
        Ok(Self {
            area_m,
            block_m,
            streets,
            oracle: OraclePerception::new(elements.clone()),
            elements,
        })
    }

    /// A route of `frames` poses from a random junction: the right lane, 1 m a frame, a
    /// random turn (never back) at every junction, staying on the grid.
    pub fn route(&self, rng: &mut Rng, frames: usize) -> Vec<Pose2> {
        const DIRS: [(i64, i64); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];
        let n = self.streets as i64;
        let mut node = (rng.random_range(0..n), rng.random_range(0..n));
        let inside = |(i, j): (i64, i64), (di, dj): (i64, i64)| {
            (0..n).contains(&(i + di)) && (0..n).contains(&(j + dj))
        };
        let pick = |rng: &mut Rng, node, back: Option<(i64, i64)>| {
            let options: Vec<(i64, i64)> = DIRS
                .iter()
                .copied()
                .filter(|&d| inside(node, d) && Some(d) != back)
                .collect();
            // A dead end (only back) turns around.
            if options.is_empty() {
                back.unwrap_or(DIRS[0])
            } else {
                options[rng.random_range(0..options.len())]
            }
        };
        let mut dir = pick(rng, node, None);
        let mut out = Vec::with_capacity(frames);
        let steps_per_block = (self.block_m / STEP_M).round() as usize;
        'drive: loop {
            let (x0, y0) = (node.0 as f64 * self.block_m, node.1 as f64 * self.block_m);
            let (dx, dy) = (dir.0 as f64, dir.1 as f64);
            let yaw = dy.atan2(dx);
            // The right lane: the heading turned by -90 degrees.
            let (ox, oy) = (dy * LANE_OFFSET_M, -dx * LANE_OFFSET_M);
            for s in 0..steps_per_block {
                if out.len() == frames {
                    break 'drive;
                }
                let d = s as f64 * STEP_M;
                if let Ok(p) = Pose2::new(x0 + dx * d + ox, y0 + dy * d + oy, yaw) {
                    out.push(p);
                }
            }
            node = (node.0 + dir.0, node.1 + dir.1);
            dir = pick(rng, node, Some((-dir.0, -dir.1)));
        }
        out
    }

    /// The encoded upload at `pose`: the window rasterized, bit-packed, zstd level 1.
    pub fn payload(&self, pose: &Pose2, rasterizer: &mut Rasterizer) -> Result<Bytes> {
        let elements = clip_to_window(&self.oracle.elements_at(pose));
        let mut raster = LocalRaster::zeros();
        rasterizer.rasterize_into(&elements, &mut raster)?;
        Ok(hrmap_core::compress(&raster.to_packed(), 1).into())
    }
}

/// One route and the payloads along it, shared by the vehicles that drive it.
pub struct Route {
    /// The poses.
    pub poses: Vec<Pose2>,
    /// The encoded upload at each pose.
    pub payloads: Vec<Bytes>,
}

/// `count` routes of `frames` poses each with their payloads (seeded: the same seed gives the
/// same routes).
pub fn routes(
    grid: &StreetGrid,
    count: usize,
    frames: usize,
    seed: u64,
) -> Result<Vec<Arc<Route>>> {
    let mut rng = seeded(seed);
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M)?;
    (0..count)
        .map(|_| {
            let poses = grid.route(&mut rng, frames);
            let payloads = poses
                .iter()
                .map(|p| grid.payload(p, &mut rasterizer))
                .collect::<Result<_>>()?;
            Ok(Arc::new(Route { poses, payloads }))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_stay_on_the_streets_and_payloads_carry_the_road() {
        let grid = StreetGrid::new(300.0, 100.0).unwrap();
        let routes = routes(&grid, 3, 250, 7).unwrap();
        assert_eq!(routes.len(), 3);
        for r in &routes {
            assert_eq!(r.poses.len(), 250);
            for w in r.poses.windows(2) {
                let d = ((w[1].x_m - w[0].x_m).powi(2) + (w[1].y_m - w[0].y_m).powi(2)).sqrt();
                // 1 m along a street, or a turn at a junction (at most the lane offsets apart).
                assert!(d <= STEP_M + 2.0 * LANE_OFFSET_M + 1e-9, "{d}");
            }
            for p in &r.poses {
                assert!((-2.0..=302.0).contains(&p.x_m) && (-2.0..=302.0).contains(&p.y_m));
                // On a street: one coordinate is a lane offset from a multiple of the block.
                let off = |v: f64| (v - (v / 100.0).round() * 100.0).abs();
                assert!(
                    (off(p.x_m) - LANE_OFFSET_M).abs() < 1e-9
                        || (off(p.y_m) - LANE_OFFSET_M).abs() < 1e-9,
                    "{p:?}"
                );
            }
            // Real rasters compress to a few hundred bytes, not to the empty raster's size.
            let sizes: Vec<usize> = r.payloads.iter().map(|b| b.len()).collect();
            let empty = hrmap_core::compress(&LocalRaster::zeros().to_packed(), 1).len();
            assert!(sizes.iter().all(|&s| s > empty), "{sizes:?} vs {empty}");
        }
        assert!(StreetGrid::new(10.0, 100.0).is_err());
        assert!(StreetGrid::new(f64::NAN, 100.0).is_err());
    }
}
