//! A vectorized map's elements inside one ego window: what a vehicle at a pose would read of
//! the vector map, as the evaluation compares it with that frame's ground truth (the MapTR
//! protocol scores elements clipped to the 60 m x 30 m window, [`crate::clip_to_window`]).

use crate::{clip_to_window, MapElement, Pose2, VectorElement};

/// How far beyond a pose its window reaches, metres (the window's circumradius is 33.6 m).
const WINDOW_REACH_M: f64 = 33.6;
/// Side of the index's cells, metres.
const CELL_M: f64 = 50.0;

/// Vector elements indexed by the cells their bounding boxes touch, for window queries.
#[derive(Debug, Clone, Default)]
pub struct VectorIndex {
    elements: Vec<VectorElement>,
    /// Per element: `[min_x, max_x, min_y, max_y]`, map metres.
    bboxes: Vec<[f64; 4]>,
    cells: std::collections::HashMap<(i64, i64), Vec<u32>>,
}

fn cell(v_m: f64) -> i64 {
    (v_m / CELL_M).floor() as i64
}

impl VectorIndex {
    /// Indexes `elements` (map metres, finite).
    pub fn new(elements: Vec<VectorElement>) -> Self {
        let mut index = Self {
            bboxes: Vec::with_capacity(elements.len()),
            ..Self::default()
        };
        for (n, e) in elements.iter().enumerate() {
            let b = e.points_map_m.iter().fold(
                [
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ],
                |b, p| {
                    [
                        b[0].min(p[0]),
                        b[1].max(p[0]),
                        b[2].min(p[1]),
                        b[3].max(p[1]),
                    ]
                },
            );
            if b[0] <= b[1] && b[2] <= b[3] {
                for i in cell(b[0])..=cell(b[1]) {
                    for j in cell(b[2])..=cell(b[3]) {
                        index.cells.entry((i, j)).or_default().push(n as u32);
                    }
                }
            }
            index.bboxes.push(b);
        }
        index.elements = elements;
        index
    }

    /// The elements indexed.
    pub fn elements(&self) -> &[VectorElement] {
        &self.elements
    }

    /// The elements that reach the window of `pose`, in its ego frame and clipped to the
    /// window (an element the window cuts may give several pieces), each with its element's
    /// confidence; in the index's element order.
    pub fn in_window(&self, pose: &Pose2) -> Vec<(MapElement, f64)> {
        let r = WINDOW_REACH_M;
        let mut near: Vec<u32> = Vec::new();
        for i in cell(pose.x_m - r)..=cell(pose.x_m + r) {
            for j in cell(pose.y_m - r)..=cell(pose.y_m + r) {
                if let Some(list) = self.cells.get(&(i, j)) {
                    near.extend_from_slice(list);
                }
            }
        }
        near.sort_unstable();
        near.dedup();
        let mut out = Vec::new();
        for n in near {
            let (b, e) = (&self.bboxes[n as usize], &self.elements[n as usize]);
            if b[1] < pose.x_m - r
                || b[0] > pose.x_m + r
                || b[3] < pose.y_m - r
                || b[2] > pose.y_m + r
            {
                continue;
            }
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
