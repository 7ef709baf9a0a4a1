//! The vector map's Chamfer AP: the map's measured regions vectorized
//! ([`hrmap_core::vectorize_region`] at the map's threshold), and each scored frame's window of
//! those vectors (clipped to the window, scored by their confidence) compared with that frame's
//! ground truth, by the same protocol as the per-frame predictions.

use hrmap_core::{
    vectorize_region, EvalFrame, EvalPred, Pose2, VectorElement, VectorIndex, VectorizeParams,
    CHANNELS,
};

use super::regions::Region;
use super::report::ReplayAp;
use super::run::replay_ap;
use super::vehicle::eval_points;
use crate::error::Result;

/// The vector elements of the measured regions' map `values` (same order). Regions cut into
/// bands of rows (one rectangle too large for a request) are joined back and vectorized in one
/// piece, so that no element is cut at a band's edge.
pub(super) fn vectorize_regions(
    regions: &[Region],
    values: &[Vec<u8>],
    s_th: u8,
) -> Result<Vec<VectorElement>> {
    let params = VectorizeParams::with_threshold(s_th);
    let mut out = Vec::new();
    let mut n = 0;
    while n < regions.len() {
        // The bands that continue regions[n] downwards.
        let mut end = n + 1;
        while end < regions.len() && {
            let (a, b) = (&regions[end - 1], &regions[end]);
            a.i0 == b.i0 && a.width == b.width && a.j0 + i64::from(a.height) == b.j0
        } {
            end += 1;
        }
        let (w, h): (usize, u32) = (
            regions[n].width as usize,
            regions[n..end].iter().map(|r| r.height).sum(),
        );
        let joined: Vec<u8> = if end == n + 1 {
            values[n].clone()
        } else {
            let mut v = Vec::with_capacity(CHANNELS * w * h as usize);
            for k in 0..CHANNELS {
                for (r, vals) in regions[n..end].iter().zip(&values[n..end]) {
                    let plane = w * r.height as usize;
                    v.extend_from_slice(&vals[k * plane..(k + 1) * plane]);
                }
            }
            v
        };
        out.extend(vectorize_region(
            &joined,
            regions[n].i0,
            regions[n].j0,
            regions[n].width,
            h,
            &params,
        )?);
        n = end;
    }
    Ok(out)
}

/// Chamfer AP of the vector map `elements` in the windows of the scored frames `frames`
/// (true poses `poses`, same order) against their ground truth (None without frames).
pub(super) fn vector_ap(
    elements: Vec<VectorElement>,
    frames: &[EvalFrame],
    poses: &[Pose2],
) -> Result<Option<ReplayAp>> {
    let index = VectorIndex::new(elements);
    let scored: Vec<EvalFrame> = frames
        .iter()
        .zip(poses)
        .map(|(f, pose)| EvalFrame {
            gt: f.gt.clone(),
            pred: index
                .in_window(pose)
                .into_iter()
                .map(|(e, confidence)| EvalPred {
                    class_id: e.class.channel(),
                    score: confidence,
                    points: eval_points(&e),
                })
                .collect(),
        })
        .collect();
    replay_ap(&scored)
}
