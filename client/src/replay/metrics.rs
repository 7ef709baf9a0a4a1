//! Map quality: per-class IoU of the thresholded global map against the ground-truth raster,
//! over the pixels that some visited window covered.

use hrmap_core::{PixelMasks, Policy, Pose2, TileMap, CHANNELS, CHANNEL_NAMES};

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

impl MapIou {
    /// `(name, IoU)` pairs.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> + '_ {
        CHANNEL_NAMES.iter().copied().zip(self.iou)
    }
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

/// IoU of `pred` (raw map values `[3, H, W]`, thresholded `> s_th`) against `gt` (0/1
/// `[3, H, W]`) over `covered` (`[H, W]`). A class absent from both scores 1.
pub fn map_iou(pred_values: &[u8], s_th: u8, gt: &[u8], covered: &[bool]) -> MapIou {
    let plane = covered.len();
    let mut iou = [0.0; CHANNELS];
    let mut precision = [0.0; CHANNELS];
    let mut recall = [0.0; CHANNELS];
    for (k, out) in iou.iter_mut().enumerate() {
        let (mut inter, mut union, mut npred, mut ngt) = (0u64, 0u64, 0u64, 0u64);
        for (i, &c) in covered.iter().enumerate() {
            if !c {
                continue;
            }
            let p = pred_values[k * plane + i] > s_th;
            let g = gt[k * plane + i] == 1;
            inter += u64::from(p && g);
            union += u64::from(p || g);
            npred += u64::from(p);
            ngt += u64::from(g);
        }
        let ratio = |a: u64, b: u64| if b == 0 { 1.0 } else { a as f64 / b as f64 };
        *out = ratio(inter, union);
        precision[k] = ratio(inter, npred);
        recall[k] = ratio(inter, ngt);
    }
    MapIou {
        miou: iou.iter().sum::<f64>() / CHANNELS as f64,
        iou,
        precision,
        recall,
        covered_pixels: covered.iter().filter(|&&c| c).count() as u64,
    }
}
