//! Map quality: per-class IoU of the thresholded global map against the ground-truth raster,
//! over the pixels that some visited window covered.

use hrmap_core::{PixelMasks, Policy, Pose2, TileMap, CHANNELS};

/// IoU per class and their mean.
#[derive(Debug, Clone, PartialEq)]
pub struct MapIou {
    /// Divider, ped crossing, boundary.
    pub iou: [f64; CHANNELS],
    /// Mean of the three.
    pub miou: f64,
    /// Precision per class (predicted pixels that are GT).
    pub precision: [f64; CHANNELS],
    /// Recall per class (GT pixels that are predicted).
    pub recall: [f64; CHANNELS],
    /// Pixels covered by some window.
    pub covered_pixels: u64,
}

/// The covered pixels of a region `[height, width]`: those whose centre falls in the window
/// of some pose (DESIGN.md's update footprint, computed by the core's merge of an all-ones
/// raster).
pub fn covered(poses: &[Pose2], i0: i64, j0: i64, width: u32, height: u32) -> Vec<bool> {
    let mut policy = Policy::paper();
    policy.params.s_plus = 1;
    policy.params.s_minus = 0;
    let mut map = TileMap::new(policy);
    let ones = PixelMasks::from_packed(&[0xFF; hrmap_core::PACKED_LEN]).expect("7,500 bytes");
    for (n, p) in poses.iter().enumerate() {
        map.apply_upload(p, &ones, n as u64 + 1);
    }
    let values = map.region(i0, j0, width, height).expect("a valid region");
    values[..width as usize * height as usize]
        .iter()
        .map(|&v| v > 0)
        .collect()
}

/// Pixel counts behind the IoU, summed over regions.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IouCounts {
    /// Predicted and GT, per class.
    pub inter: [u64; CHANNELS],
    /// Predicted or GT, per class.
    pub union: [u64; CHANNELS],
    /// Predicted, per class.
    pub pred: [u64; CHANNELS],
    /// GT, per class.
    pub gt: [u64; CHANNELS],
    /// Covered pixels.
    pub covered: u64,
}

impl IouCounts {
    /// Adds a region: `pred` (raw map values `[3, H, W]`, thresholded `> s_th`) against `gt`
    /// (0/1 `[3, H, W]`) over `covered` (`[H, W]`).
    pub fn add(&mut self, pred_values: &[u8], s_th: u8, gt: &[u8], covered: &[bool]) {
        let plane = covered.len();
        for k in 0..CHANNELS {
            for (i, &c) in covered.iter().enumerate() {
                if !c {
                    continue;
                }
                let p = pred_values[k * plane + i] > s_th;
                let g = gt[k * plane + i] == 1;
                self.inter[k] += u64::from(p && g);
                self.union[k] += u64::from(p || g);
                self.pred[k] += u64::from(p);
                self.gt[k] += u64::from(g);
            }
        }
        self.covered += covered.iter().filter(|&&c| c).count() as u64;
    }

    /// The ratios. A class absent from both scores 1.
    pub fn finish(&self) -> MapIou {
        let ratio = |a: u64, b: u64| if b == 0 { 1.0 } else { a as f64 / b as f64 };
        let iou: [f64; CHANNELS] = std::array::from_fn(|k| ratio(self.inter[k], self.union[k]));
        MapIou {
            miou: iou.iter().sum::<f64>() / CHANNELS as f64,
            iou,
            precision: std::array::from_fn(|k| ratio(self.inter[k], self.pred[k])),
            recall: std::array::from_fn(|k| ratio(self.inter[k], self.gt[k])),
            covered_pixels: self.covered,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_sum_over_regions_and_an_absent_class_scores_one() {
        // Two 1 x 2 regions, both pixels covered. Dividers: region a predicts both pixels
        // (values 200, 10 > s_th = 5) where GT has one; region b predicts none of its one GT
        // pixel. No ped crossings anywhere. Boundaries: identical.
        let a_pred = [200, 10, 0, 0, 7, 0];
        let a_gt = [1, 0, 0, 0, 1, 0];
        let b_pred = [0, 0, 0, 0, 0, 9];
        let b_gt = [0, 1, 0, 0, 0, 1];
        let mut c = IouCounts::default();
        c.add(&a_pred, 5, &a_gt, &[true, true]);
        c.add(&b_pred, 5, &b_gt, &[true, true]);
        let m = c.finish();
        assert_eq!(m.covered_pixels, 4);
        // Divider: intersection 1, union 3; precision 1/2, recall 1/2.
        assert!((m.iou[0] - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!((m.precision[0], m.recall[0]), (0.5, 0.5));
        assert_eq!(m.iou[1], 1.0);
        assert_eq!(m.iou[2], 1.0);
        assert!((m.miou - (1.0 / 3.0 + 2.0) / 3.0).abs() < 1e-12);
        // Uncovered pixels do not count.
        let mut d = IouCounts::default();
        d.add(&a_pred, 5, &a_gt, &[true, false]);
        assert_eq!(d.finish().iou[0], 1.0);
    }
}
