//! Which elements can reach a pose's window: a spatial index of the elements' bounding boxes
//! (map metres) by the squares they meet, so that a look at a pose visits the few squares its
//! reach meets, not every element of the map. The oracle perception and the vector map's
//! window query share it.

use std::collections::HashMap;

use crate::Pose2;

/// How far from a pose an element can reach its window, metres (the window's circumcircle is
/// 33.6 m; anything wholly farther cannot reach it).
pub const WINDOW_REACH_M: f64 = 34.0;
/// Side of the index's squares, metres.
const CELL_M: f64 = 64.0;

fn cell_range(lo: f64, hi: f64) -> std::ops::RangeInclusive<i64> {
    (lo / CELL_M).floor() as i64..=(hi / CELL_M).floor() as i64
}

/// Elements' bounding boxes, indexed by the [`CELL_M`] squares they meet.
#[derive(Debug, Clone, Default)]
pub struct WindowIndex {
    /// Per element: `[lo_x, hi_x, lo_y, hi_y]`.
    bboxes: Vec<[f64; 4]>,
    /// The elements whose box meets each square, in list order.
    cells: HashMap<(i64, i64), Vec<u32>>,
}

impl WindowIndex {
    /// Indexes elements given by their points (map metres), in order.
    pub fn new<'a>(elements: impl IntoIterator<Item = &'a [[f64; 2]]>) -> Self {
        let mut index = Self::default();
        for (n, points) in elements.into_iter().enumerate() {
            let b = points.iter().fold(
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
            // An element without points has no box and reaches nothing.
            if b.iter().all(|v| v.is_finite()) {
                for i in cell_range(b[0], b[1]) {
                    for j in cell_range(b[2], b[3]) {
                        index.cells.entry((i, j)).or_default().push(n as u32);
                    }
                }
            }
            index.bboxes.push(b);
        }
        index
    }

    /// The positions (ascending) of the elements whose box comes within [`WINDOW_REACH_M`]
    /// of `pose` along both axes.
    pub fn near(&self, pose: &Pose2) -> Vec<usize> {
        let r = WINDOW_REACH_M;
        let mut near: Vec<u32> = Vec::new();
        for i in cell_range(pose.x_m - r, pose.x_m + r) {
            for j in cell_range(pose.y_m - r, pose.y_m + r) {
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
                let b = self.bboxes[n];
                b[1] >= pose.x_m - r
                    && b[0] <= pose.x_m + r
                    && b[3] >= pose.y_m - r
                    && b[2] <= pose.y_m + r
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_finds_the_elements_within_reach_across_squares_and_skips_empty_ones() {
        let far = [[1000.0, 1000.0], [1001.0, 1000.0]];
        let across = [[-100.0, 5.0], [100.0, 5.0]];
        let near_edge = [[33.9, 0.0], [40.0, 0.0]];
        let index = WindowIndex::new([&far[..], &[][..], &across[..], &near_edge[..]]);
        let pose = Pose2::new(0.0, 0.0, 0.0).unwrap();
        assert_eq!(index.near(&pose), vec![2, 3]);
        let beyond = Pose2::new(-0.2, 0.0, 0.0).unwrap();
        assert_eq!(index.near(&beyond), vec![2]);
    }
}
