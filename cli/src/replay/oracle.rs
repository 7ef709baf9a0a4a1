//! Oracle perception: the ground-truth elements of the map, seen from the pose.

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
            .collect();
        Self {
            elements,
            bboxes: Arc::new(bboxes),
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
        // The window's circumcircle is 33.6 m; anything wholly farther cannot reach it.
        let reach = 34.0;
        self.elements
            .iter()
            .zip(self.bboxes.iter())
            .enumerate()
            .filter(|(_, (_, &(lo_x, hi_x, lo_y, hi_y)))| {
                hi_x >= pose.x_m - reach
                    && lo_x <= pose.x_m + reach
                    && hi_y >= pose.y_m - reach
                    && lo_y <= pose.y_m + reach
            })
            .map(|(n, (e, _))| {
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
