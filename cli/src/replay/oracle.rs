//! Oracle perception: the ground-truth elements of the map, seen from the pose.

use std::sync::Arc;

use hrmap_core::{MapElement, Pose2, Priors, WindowIndex};

use hrmap_client::{Perception, PerceptionError};
use hrmap_core::MapFrameElement;

/// Returns the map's elements near the window, in the ego frame of the pose.
#[derive(Clone)]
pub struct OraclePerception {
    elements: Arc<Vec<MapFrameElement>>,
    /// Which elements can reach a pose's window, computed once.
    index: Arc<WindowIndex>,
}

impl OraclePerception {
    /// An oracle over these city-frame elements.
    pub fn new(elements: Arc<Vec<MapFrameElement>>) -> Self {
        let index = WindowIndex::new(elements.iter().map(|e| e.points_map_m.as_slice()));
        Self {
            elements,
            index: Arc::new(index),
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
        self.index
            .near(pose)
            .into_iter()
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
