//! Recovery counted per pixel of the changed road, in the traversals that saw that pixel.
//!
//! A whole-map change (every divider moved) is seen in part by every vehicle, so counting the
//! traversals of "the changed road" by pass and vehicle adds up stretches that different
//! vehicles saw. This counts, for each pixel whose ground truth changed, the traversals whose
//! windows held it: after the change the fleet drives one vehicle at a time, the map is read
//! after each traversal that sees a tracked pixel, and a pixel has recovered after the
//! traversals it took to be right (prior exactly where the changed world has an element, in
//! all three classes) for good.

use hrmap_core::{Pose2, CHANNELS, RES_M};
use serde::Serialize;

use super::change::window_holds;
use super::regions::Region;

/// The per-pixel recovery of a replay with a change (`report.json` `pixel_recovery`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PixelRecovery {
    /// Pixels whose ground truth changed, inside the covered area.
    pub pixels: usize,
    /// Of those, the ones the map had right after the last pass before the change (the others
    /// were wrong already and are not counted below).
    pub right_before: usize,
    /// Share of `right_before` pixels that are right at the end.
    pub right_at_end: f64,
    /// Share of `right_before` pixels right for good within 3 traversals of that pixel.
    pub within_3_traversals: f64,
    /// Traversals until right for good, over the pixels right at the end: median, 90th
    /// percentile and most (None when no pixel is).
    pub traversals_p50: Option<u32>,
    /// 90th percentile.
    pub traversals_p90: Option<u32>,
    /// Most.
    pub traversals_max: Option<u32>,
}

/// Tracks the changed pixels over a replay's passes after a change.
pub struct PixelTraversals {
    /// Per tracked pixel: its region and its offset in the region's plane.
    at: Vec<(usize, usize)>,
    /// Per vehicle: the tracked pixels its route's windows hold (indices into `at`).
    covers: Vec<Vec<u32>>,
    /// Per tracked pixel: traversals that held it since the change.
    seen: Vec<u32>,
    /// Per tracked pixel: the traversals after which it has been right since (None: wrong).
    right_since: Vec<Option<u32>>,
    /// Per tracked pixel: right against the old world after the last pass before the change.
    right_before: Vec<bool>,
}

impl PixelTraversals {
    /// The pixels of `regions` whose GT differs in `after` (the changed world's GT per region),
    /// and which of them each vehicle's route (its poses) sees.
    pub fn new(regions: &[Region], after: &[Vec<u8>], routes: &[Vec<Pose2>]) -> Self {
        let (at, centres) = differing_pixels(regions, after);
        let covers = covering(&centres, routes);
        let n = at.len();
        Self {
            at,
            covers,
            seen: vec![0; n],
            right_since: vec![None; n],
            right_before: vec![false; n],
        }
    }

    /// Whether vehicle `v`'s traversal sees a tracked pixel.
    pub fn sees(&self, v: usize) -> bool {
        self.covers.get(v).is_some_and(|c| !c.is_empty())
    }

    /// Records which pixels the map (`values` per region, raw) has right against the world
    /// before the change (`regions`' own GT).
    pub fn mark_before(&mut self, regions: &[Region], values: &[Vec<u8>], s_th: u8) {
        for (t, &(n, p)) in self.at.iter().enumerate() {
            self.right_before[t] = right(&values[n], &regions[n].gt, p, s_th);
        }
    }

    /// After vehicle `v`'s traversal: counts it for the pixels it saw, then updates which
    /// pixels the map (`values`) has right against the changed world (`after`).
    pub fn after_traversal(&mut self, v: usize, values: &[Vec<u8>], after: &[Vec<u8>], s_th: u8) {
        for &t in &self.covers[v] {
            self.seen[t as usize] += 1;
        }
        for (t, &(n, p)) in self.at.iter().enumerate() {
            if right(&values[n], &after[n], p, s_th) {
                self.right_since[t].get_or_insert(self.seen[t]);
            } else {
                self.right_since[t] = None;
            }
        }
    }

    /// The summary (see [`PixelRecovery`]).
    pub fn summary(&self) -> PixelRecovery {
        let counted: Vec<Option<u32>> = (0..self.at.len())
            .filter(|&t| self.right_before[t])
            .map(|t| self.right_since[t])
            .collect();
        let mut done: Vec<u32> = counted.iter().flatten().copied().collect();
        done.sort_unstable();
        let share = |n: usize| n as f64 / counted.len().max(1) as f64;
        // Nearest rank: the smallest value with at least a share q of the values at or below.
        let quantile = |q: f64| {
            (!done.is_empty())
                .then(|| done[((done.len() as f64 * q).ceil() as usize).clamp(1, done.len()) - 1])
        };
        PixelRecovery {
            pixels: self.at.len(),
            right_before: counted.len(),
            right_at_end: share(done.len()),
            within_3_traversals: share(done.iter().filter(|&&n| n <= 3).count()),
            traversals_p50: quantile(0.5),
            traversals_p90: quantile(0.9),
            traversals_max: done.last().copied(),
        }
    }
}

/// The covered pixels of `regions` whose GT differs from `other`'s (`[3, H, W]` per region) in
/// some class: each as (region, offset in its plane), and their centres in the map frame.
#[allow(clippy::type_complexity)]
pub fn differing_pixels(
    regions: &[Region],
    other: &[Vec<u8>],
) -> (Vec<(usize, usize)>, Vec<(f64, f64)>) {
    let mut at = Vec::new();
    let mut centres = Vec::new();
    for (n, (r, gt)) in regions.iter().zip(other).enumerate() {
        let plane = r.covered.len();
        let w = r.width as usize;
        for p in (0..plane).filter(|&p| r.covered[p]) {
            if (0..CHANNELS).any(|k| r.gt[k * plane + p] != gt[k * plane + p]) {
                at.push((n, p));
                let (i, j) = (r.i0 + (p % w) as i64, r.j0 + (p / w) as i64);
                centres.push(((i as f64 + 0.5) * RES_M, (j as f64 + 0.5) * RES_M));
            }
        }
    }
    (at, centres)
}

/// Per route (its poses), the indices of the `centres` (map frame) that some pose's window
/// (60 m by 30 m about the ego) holds: the pixels a traversal of the route sees.
pub fn covering(centres: &[(f64, f64)], routes: &[Vec<Pose2>]) -> Vec<Vec<u32>> {
    routes
        .iter()
        .map(|poses| {
            (0..centres.len() as u32)
                .filter(|&t| {
                    let (x, y) = centres[t as usize];
                    poses.iter().any(|p| window_holds(p, x, y))
                })
                .collect()
        })
        .collect()
}

/// Whether pixel `p` of a region's raw values is a prior exactly where `gt` (`[3, H, W]`) has
/// an element, in every class.
fn right(values: &[u8], gt: &[u8], p: usize, s_th: u8) -> bool {
    let plane = values.len() / CHANNELS;
    (0..CHANNELS).all(|k| (values[k * plane + p] > s_th) == (gt[k * plane + p] != 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn region() -> Region {
        // 4 x 1 pixels at the origin, all covered; a divider on pixels 0 and 1.
        let mut gt = vec![0u8; 12];
        gt[0] = 1;
        gt[1] = 1;
        Region {
            i0: 0,
            j0: 0,
            width: 4,
            height: 1,
            gt,
            covered: vec![true; 4],
        }
    }

    #[test]
    fn counts_traversals_per_pixel_until_right_for_good() {
        let r = region();
        // The divider moves from pixels 0-1 to pixels 1-2: pixels 0 and 2 change.
        let mut after = vec![0u8; 12];
        after[1] = 1;
        after[2] = 1;
        let near = vec![Pose2::new(0.5, 0.1, 0.0).unwrap()];
        let far = vec![Pose2::new(500.0, 0.0, 0.0).unwrap()];
        let mut t = PixelTraversals::new(std::slice::from_ref(&r), &[after.clone()], &[near, far]);
        assert_eq!(t.at.len(), 2);
        assert!(t.sees(0) && !t.sees(1));
        let s_th = 10;
        let map = |px: [u8; 4]| {
            let mut v = vec![0u8; 12];
            v[..4].copy_from_slice(&px);
            vec![v]
        };
        t.mark_before(std::slice::from_ref(&r), &map([20, 20, 0, 0]), s_th);
        // Traversal 1: pixel 0 forgotten; traversal 2: pixel 2 learnt; vehicle 1 never sees
        // them; traversal 3: pixel 0 wrong again, traversal 4 right again.
        t.after_traversal(0, &map([0, 20, 0, 0]), &[after.clone()], s_th);
        t.after_traversal(1, &map([0, 20, 0, 0]), &[after.clone()], s_th);
        t.after_traversal(0, &map([0, 20, 20, 0]), &[after.clone()], s_th);
        t.after_traversal(0, &map([20, 20, 20, 0]), &[after.clone()], s_th);
        t.after_traversal(0, &map([0, 20, 20, 0]), &[after.clone()], s_th);
        let s = t.summary();
        assert_eq!((s.pixels, s.right_before), (2, 2));
        assert_eq!(s.right_at_end, 1.0);
        assert_eq!((s.traversals_p50, s.traversals_max), (Some(2), Some(4)));
        assert_eq!(s.within_3_traversals, 0.5);
    }
}
