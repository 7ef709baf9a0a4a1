//! A vectorized map's elements inside one ego window: what a vehicle at a pose would read of
//! the vector map, as the evaluation compares it with that frame's ground truth (the MapTR
//! protocol scores elements clipped to the 60 m x 30 m window, [`crate::clip_to_window`]).

use crate::{clip_to_window, MapElement, Pose2, VectorElement, WindowIndex};

/// Vector elements indexed for window queries ([`WindowIndex`]).
#[derive(Debug, Clone, Default)]
pub struct VectorIndex {
    elements: Vec<VectorElement>,
    index: WindowIndex,
}

impl VectorIndex {
    /// Indexes `elements` (map metres).
    pub fn new(elements: Vec<VectorElement>) -> Self {
        let index = WindowIndex::new(elements.iter().map(|e| e.points_map_m.as_slice()));
        Self { elements, index }
    }

    /// The elements indexed.
    pub fn elements(&self) -> &[VectorElement] {
        &self.elements
    }

    /// The elements that reach the window of `pose`, in its ego frame and clipped to the
    /// window (an element the window cuts may give several pieces), each with its element's
    /// confidence; in the index's element order.
    pub fn in_window(&self, pose: &Pose2) -> Vec<(MapElement, f64)> {
        let mut out = Vec::new();
        for n in self.index.near(pose) {
            let e = &self.elements[n];
            let ego = MapElement::new(e.class, pose.points_map_to_ego(&e.points_map_m));
            for piece in clip_to_window(std::slice::from_ref(&ego)) {
                out.push((piece, e.confidence));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ElementClass;

    fn element(class: ElementClass, points_map_m: Vec<[f64; 2]>, confidence: f64) -> VectorElement {
        VectorElement {
            class,
            points_map_m,
            confidence,
        }
    }

    #[test]
    fn a_window_sees_the_clipped_pieces_of_the_elements_it_reaches_in_its_ego_frame() {
        let index = VectorIndex::new(vec![
            // Crosses the window of a pose at (100, 50), yaw 90 degrees, along map x.
            element(ElementClass::Divider, vec![[0.0, 52.0], [200.0, 52.0]], 0.8),
            // Far away.
            element(
                ElementClass::Boundary,
                vec![[1000.0, 0.0], [1010.0, 0.0]],
                0.9,
            ),
            // A crossing straddling the window's front edge.
            element(
                ElementClass::PedCrossing,
                vec![[98.0, 75.0], [102.0, 75.0], [102.0, 85.0], [98.0, 85.0]],
                0.5,
            ),
        ]);
        let pose = Pose2::new(100.0, 50.0, std::f64::consts::FRAC_PI_2).unwrap();
        let seen = index.in_window(&pose);
        assert_eq!(seen.len(), 2, "{seen:?}");
        let (divider, c) = &seen[0];
        assert_eq!((divider.class, *c), (ElementClass::Divider, 0.8));
        // Map y = 52 is ego x = 2; map x runs along ego -y, clipped to the 15 m half width.
        for p in &divider.points_ego_m {
            assert!(
                (p[0] - 2.0).abs() < 1e-9 && p[1].abs() <= 15.0 + 1e-9,
                "{p:?}"
            );
        }
        let (crossing, c) = &seen[1];
        assert_eq!((crossing.class, *c), (ElementClass::PedCrossing, 0.5));
        let max_x = crossing
            .points_ego_m
            .iter()
            .map(|p| p[0])
            .fold(f64::MIN, f64::max);
        assert!(
            (max_x - 30.0).abs() < 1e-9,
            "clipped at the front edge: {crossing:?}"
        );
    }

    #[test]
    fn an_empty_index_sees_nothing() {
        let pose = Pose2::new(0.0, 0.0, 0.0).unwrap();
        assert!(VectorIndex::new(Vec::new()).in_window(&pose).is_empty());
    }
}
