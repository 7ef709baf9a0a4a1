//! Oracle perception: the ground-truth elements of the map, seen from the pose.

use std::collections::HashMap;
use std::sync::Arc;

use hrmap_core::{MapElement, Pose2, Priors};

use hrmap_client::{Perception, PerceptionError};
use hrmap_core::MapFrameElement;

/// Returns the map's elements near the window, in the ego frame of the pose.
#[derive(Clone)]
pub struct OraclePerception {
    elements: Arc<Vec<MapFrameElement>>,
    /// Bounding box `(lo_x, hi_x, lo_y, hi_y)` of each element, computed once.
    bboxes: Arc<Vec<(f64, f64, f64, f64)>>,
    /// The elements whose box meets each [`CELL_M`] square, in list order: a look at a pose
    /// visits the few squares its reach meets, not every element of the map.
    cells: Arc<HashMap<(i64, i64), Vec<u32>>>,
}

/// Side of the squares of the spatial index, metres.
const CELL_M: f64 = 64.0;

/// The window's circumcircle is 33.6 m; anything wholly farther cannot reach it.
const REACH_M: f64 = 34.0;

fn cell_range(lo: f64, hi: f64) -> std::ops::RangeInclusive<i64> {
    (lo / CELL_M).floor() as i64..=(hi / CELL_M).floor() as i64
}

impl OraclePerception {
    /// An oracle over these city-frame elements.
    pub fn new(elements: Arc<Vec<MapFrameElement>>) -> Self {
        let bboxes = elements
            .iter()
            .map(|e| {
                e.points_map_m.iter().fold(
                    (
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                    ),
                    |(a, b, c, d), p| (a.min(p[0]), b.max(p[0]), c.min(p[1]), d.max(p[1])),
                )
            })
            .collect::<Vec<_>>();
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (n, &(lo_x, hi_x, lo_y, hi_y)) in bboxes.iter().enumerate() {
            // An element without points has no box and reaches nothing.
            if !(lo_x.is_finite() && hi_x.is_finite() && lo_y.is_finite() && hi_y.is_finite()) {
                continue;
            }
            for i in cell_range(lo_x, hi_x) {
                for j in cell_range(lo_y, hi_y) {
                    cells.entry((i, j)).or_default().push(n as u32);
                }
            }
        }
        Self {
            elements,
            bboxes: Arc::new(bboxes),
            cells: Arc::new(cells),
        }
    }
}

impl OraclePerception {
    /// Every GT element, map frame.
    pub fn elements(&self) -> &[MapFrameElement] {
        &self.elements
    }

    /// The elements that can reach the window of `pose`, in its ego frame (unclipped).
    pub fn elements_at(&self, pose: &Pose2) -> Vec<MapElement> {
        self.elements_at_indexed(pose)
            .into_iter()
            .map(|(_, e)| e)
            .collect()
    }

    /// [`Self::elements_at`] with each element's position in the oracle's list.
    pub fn elements_at_indexed(&self, pose: &Pose2) -> Vec<(usize, MapElement)> {
        let reach = REACH_M;
        let mut near: Vec<u32> = Vec::new();
        for i in cell_range(pose.x_m - reach, pose.x_m + reach) {
            for j in cell_range(pose.y_m - reach, pose.y_m + reach) {
                if let Some(list) = self.cells.get(&(i, j)) {
                    near.extend_from_slice(list);
                }
            }
        }
        near.sort_unstable();
        near.dedup();
        near.into_iter()
            .map(|n| n as usize)
            .filter(|&n| {
                let (lo_x, hi_x, lo_y, hi_y) = self.bboxes[n];
                hi_x >= pose.x_m - reach
                    && lo_x <= pose.x_m + reach
                    && hi_y >= pose.y_m - reach
                    && lo_y <= pose.y_m + reach
            })
            .map(|n| {
                let e = &self.elements[n];
                (
                    n,
                    MapElement::new(e.class, pose.points_map_to_ego(&e.points_map_m)),
                )
            })
            .collect()
    }
}

impl Perception for OraclePerception {
    type Frame = ();

    fn perceive(
        &mut self,
        _: &(),
        pose: &Pose2,
        _: &Priors,
    ) -> Result<Vec<MapElement>, PerceptionError> {
        Ok(self.elements_at(pose))
    }
}
