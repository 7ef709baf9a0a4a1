//! Chamfer AP, the community protocol of MapTR for vectorized map perception:
//!
//! - every polyline, prediction and ground truth, is resampled to 100 points evenly spaced by
//!   arc length;
//! - the Chamfer distance of two polylines is the mean of the two directed mean nearest-point
//!   distances;
//! - per frame and class, predictions in descending score order: a prediction is a true
//!   positive when its nearest GT (by Chamfer, among all the frame's GT of its class) is within
//!   the threshold and not yet taken, otherwise a false positive;
//! - precision and recall are pooled over all frames (predictions sorted by score, ties in
//!   input order); AP is the area under the PR curve made monotone (VOC "area"); a class with no
//!   GT has AP 0;
//! - mAP is the mean over classes and thresholds.

use crate::CoreError;

/// Points each polyline is resampled to.
pub const EVAL_SAMPLES: usize = 100;

/// `n` points evenly spaced by arc length along `points` (at least one point). A polyline of
/// zero length gives `n` copies of its first point.
pub fn resample_polyline(points: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let mut cum = Vec::with_capacity(points.len());
    let mut total = 0.0;
    cum.push(0.0);
    for w in points.windows(2) {
        total += ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
        cum.push(total);
    }
    if total <= 0.0 || n < 2 {
        return vec![points[0]; n];
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    for i in 0..n {
        let target = total * i as f64 / (n - 1) as f64;
        while seg + 2 < cum.len() && cum[seg + 1] < target {
            seg += 1;
        }
        let (a, b) = (points[seg], points[seg + 1]);
        let len = cum[seg + 1] - cum[seg];
        let t = if len > 0.0 {
            ((target - cum[seg]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
    out
}

/// The Chamfer distance of two resampled polylines.
pub fn chamfer_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let directed = |p: &[[f64; 2]], q: &[[f64; 2]]| {
        p.iter()
            .map(|x| {
                q.iter()
                    .map(|y| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .sum::<f64>()
            / p.len() as f64
    };
    0.5 * (directed(a, b) + directed(b, a))
}

/// A ground-truth element of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalGt {
    /// Class index.
    pub class_id: usize,
    /// Points, metres.
    pub points: Vec<[f64; 2]>,
}

/// A predicted element of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPred {
    /// Class index.
    pub class_id: usize,
    /// Confidence.
    pub score: f64,
    /// Points, metres.
    pub points: Vec<[f64; 2]>,
}

/// One frame's ground truth and predictions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalFrame {
    /// Ground truth.
    pub gt: Vec<EvalGt>,
    /// Predictions.
    pub pred: Vec<EvalPred>,
}

/// AP per class and threshold.
#[derive(Debug, Clone, PartialEq)]
pub struct ApReport {
    /// `ap[class][threshold]`.
    pub ap: Vec<Vec<f64>>,
    /// Mean over classes and thresholds.
    pub mean_ap: f64,
    /// GT elements per class.
    pub num_gt: Vec<usize>,
    /// Predictions per class.
    pub num_pred: Vec<usize>,
}

fn check(frames: &[EvalFrame], num_classes: usize, thresholds_m: &[f64]) -> Result<(), CoreError> {
    let bad = CoreError::InvalidEval;
    if num_classes == 0 || thresholds_m.is_empty() {
        return Err(bad(
            "evaluation needs at least one class and one threshold".into()
        ));
    }
    if let Some(t) = thresholds_m.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
        return Err(bad(format!("threshold {t} m is not a positive distance")));
    }
    for (f, frame) in frames.iter().enumerate() {
        let elements = frame
            .gt
            .iter()
            .map(|g| ("gt", g.class_id, &g.points, 0.0))
            .chain(
                frame
                    .pred
                    .iter()
                    .map(|p| ("pred", p.class_id, &p.points, p.score)),
            );
        for (i, (kind, class_id, points, score)) in elements.enumerate() {
            let at = format!("frame {f}, {kind} element {i}");
            if class_id >= num_classes {
                return Err(bad(format!(
                    "{at}: class_id {class_id} is not below {num_classes}"
                )));
            }
            if points.is_empty() {
                return Err(bad(format!("{at}: no points")));
            }
            if points.iter().flatten().any(|v| !v.is_finite()) || !score.is_finite() {
                return Err(bad(format!("{at}: a value is not finite")));
            }
        }
    }
    Ok(())
}

/// VOC "area" AP from true-positive flags with their scores.
fn average_precision(mut scored: Vec<(f64, bool)>, num_gt: usize) -> f64 {
    if num_gt == 0 {
        return 0.0;
    }
    // Stable: equal scores keep their input order.
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut recall = vec![0.0];
    let mut precision = vec![0.0];
    for (_, hit) in scored {
        if hit {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        recall.push(tp / num_gt as f64);
        precision.push(tp / (tp + fp));
    }
    recall.push(1.0);
    precision.push(0.0);
    for i in (0..precision.len() - 1).rev() {
        precision[i] = precision[i].max(precision[i + 1]);
    }
    (1..recall.len())
        .filter(|&i| recall[i] != recall[i - 1])
        .map(|i| (recall[i] - recall[i - 1]) * precision[i])
        .sum()
}

/// Chamfer AP of `frames` for `num_classes` classes at each threshold (metres).
pub fn chamfer_ap(
    frames: &[EvalFrame],
    num_classes: usize,
    thresholds_m: &[f64],
) -> Result<ApReport, CoreError> {
    check(frames, num_classes, thresholds_m)?;
    let mut ap = vec![vec![0.0; thresholds_m.len()]; num_classes];
    let mut num_gt = vec![0; num_classes];
    let mut num_pred = vec![0; num_classes];
    for (k, ap_k) in ap.iter_mut().enumerate() {
        // Per frame: the class's GT, its predictions by score, and their Chamfer distances.
        let mut per_frame = Vec::with_capacity(frames.len());
        for frame in frames {
            let gts: Vec<Vec<[f64; 2]>> = frame
                .gt
                .iter()
                .filter(|g| g.class_id == k)
                .map(|g| resample_polyline(&g.points, EVAL_SAMPLES))
                .collect();
            let mut preds: Vec<&EvalPred> = frame.pred.iter().filter(|p| p.class_id == k).collect();
            preds.sort_by(|a, b| b.score.total_cmp(&a.score));
            let dists: Vec<(f64, Vec<f64>)> = preds
                .iter()
                .map(|p| {
                    let r = resample_polyline(&p.points, EVAL_SAMPLES);
                    (
                        p.score,
                        gts.iter().map(|g| chamfer_distance(&r, g)).collect(),
                    )
                })
                .collect();
            num_gt[k] += gts.len();
            num_pred[k] += preds.len();
            per_frame.push((gts.len(), dists));
        }
        for (t, &thr) in thresholds_m.iter().enumerate() {
            let mut scored = Vec::new();
            for (n_gt, dists) in &per_frame {
                let mut taken = vec![false; *n_gt];
                for (score, d) in dists {
                    let nearest = d.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1));
                    let hit = match nearest {
                        Some((j, &dist)) if dist <= thr && !taken[j] => {
                            taken[j] = true;
                            true
                        }
                        _ => false,
                    };
                    scored.push((*score, hit));
                }
            }
            ap_k[t] = average_precision(scored, num_gt[k]);
        }
    }
    let count = (num_classes * thresholds_m.len()) as f64;
    let mean_ap = ap.iter().flatten().sum::<f64>() / count;
    Ok(ApReport {
        ap,
        mean_ap,
        num_gt,
        num_pred,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(y: f64) -> Vec<[f64; 2]> {
        vec![[-10.0, y], [10.0, y]]
    }

    fn gt(class_id: usize, points: Vec<[f64; 2]>) -> EvalGt {
        EvalGt { class_id, points }
    }

    fn pred(class_id: usize, score: f64, points: Vec<[f64; 2]>) -> EvalPred {
        EvalPred {
            class_id,
            score,
            points,
        }
    }

    #[test]
    fn resampling_is_even_by_arc_length() {
        let r = resample_polyline(&[[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]], 8);
        assert_eq!(r.len(), 8);
        assert_eq!(r[0], [0.0, 0.0]);
        assert_eq!(r[7], [3.0, 4.0]);
        for w in r.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
            // 7 m in 7 steps; the step across the corner is a chord, shorter than 1 m
            assert!(d <= 1.0 + 1e-12 && d > 0.7, "{d}");
        }
        assert_eq!(
            resample_polyline(&[[1.0, 2.0], [1.0, 2.0]], 3),
            vec![[1.0, 2.0]; 3]
        );
        assert_eq!(resample_polyline(&[[1.0, 2.0]], 2), vec![[1.0, 2.0]; 2]);
    }

    #[test]
    fn a_two_point_and_a_fifty_point_copy_of_a_line_match() {
        let two = line(0.0);
        let fifty: Vec<[f64; 2]> = (0..50)
            .map(|i| [-10.0 + 20.0 * i as f64 / 49.0, 0.0])
            .collect();
        let a = resample_polyline(&two, EVAL_SAMPLES);
        let b = resample_polyline(&fifty, EVAL_SAMPLES);
        assert!(chamfer_distance(&a, &b) < 1e-9);
        let frames = [EvalFrame {
            gt: vec![gt(0, two)],
            pred: vec![pred(0, 0.9, fifty)],
        }];
        let r = chamfer_ap(&frames, 1, &[0.5]).unwrap();
        assert_eq!(r.ap, vec![vec![1.0]]);
    }

    #[test]
    fn perfect_predictions_give_ap_one() {
        let frames: Vec<EvalFrame> = (0..3)
            .map(|f| EvalFrame {
                gt: vec![gt(0, line(f as f64)), gt(1, line(-5.0)), gt(2, line(7.0))],
                pred: vec![
                    pred(0, 0.8, line(f as f64)),
                    pred(1, 0.7, line(-5.0)),
                    pred(2, 0.6, line(7.0)),
                ],
            })
            .collect();
        let r = chamfer_ap(&frames, 3, &[0.5, 1.0, 1.5]).unwrap();
        assert!(r.ap.iter().flatten().all(|&a| a == 1.0));
        assert_eq!(r.mean_ap, 1.0);
        assert_eq!(r.num_gt, vec![3, 3, 3]);
    }

    #[test]
    fn a_duplicate_and_a_far_prediction_are_false_positives() {
        let frames = [EvalFrame {
            gt: vec![gt(0, line(0.0)), gt(0, line(5.0))],
            pred: vec![
                pred(0, 0.9, line(0.1)), // TP
                pred(0, 0.8, line(0.0)), // duplicate of the same GT: FP
                pred(0, 0.7, line(5.8)), // 0.8 m from GT 2: FP at 0.5 m, TP at 1.0 m
            ],
        }];
        let r = chamfer_ap(&frames, 1, &[0.5, 1.0]).unwrap();
        // 0.5 m: TP, FP, FP -> recall 0.5 at precision 1: AP 0.5
        assert!((r.ap[0][0] - 0.5).abs() < 1e-12);
        // 1.0 m: TP, FP, TP -> recall 0.5 @ 1, recall 1 @ 2/3: AP 0.5 + 0.5 * 2/3
        assert!((r.ap[0][1] - (0.5 + 0.5 * 2.0 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn precision_and_recall_pool_over_frames() {
        // A low-scoring TP in frame 1 ranks after a high-scoring FP in frame 2.
        let frames = [
            EvalFrame {
                gt: vec![gt(0, line(0.0))],
                pred: vec![pred(0, 0.3, line(0.0))],
            },
            EvalFrame {
                gt: vec![gt(0, line(0.0))],
                pred: vec![pred(0, 0.9, line(3.0)), pred(0, 0.8, line(0.0))],
            },
        ];
        let r = chamfer_ap(&frames, 1, &[0.5]).unwrap();
        // ranking: FP (0.9), TP (0.8), TP (0.3): recall 0.5 @ 1/2, 1 @ 2/3 -> monotone: 2/3
        assert!((r.ap[0][0] - 2.0 / 3.0).abs() < 1e-12, "{:?}", r.ap);
    }

    #[test]
    fn bad_input_is_refused() {
        let frames = [EvalFrame {
            gt: vec![gt(3, line(0.0))],
            pred: vec![],
        }];
        assert!(chamfer_ap(&frames, 3, &[0.5])
            .unwrap_err()
            .to_string()
            .contains("class_id 3"));
        let frames = [EvalFrame {
            gt: vec![],
            pred: vec![pred(0, 0.5, vec![])],
        }];
        assert!(chamfer_ap(&frames, 3, &[0.5])
            .unwrap_err()
            .to_string()
            .contains("no points"));
        assert!(chamfer_ap(&[], 3, &[]).is_err());
        assert!(chamfer_ap(&[], 3, &[-1.0]).is_err());
        // No GT of a class: AP 0 for it.
        let r = chamfer_ap(&[EvalFrame::default()], 2, &[1.0]).unwrap();
        assert_eq!(r.ap, vec![vec![0.0], vec![0.0]]);
    }
}
