//! Decoding the model's outputs: every (instance, class) pair whose score exceeds the
//! threshold (0.4 by default, as the official implementation) becomes an element with that
//! class, its score and the instance's 20 points in ego metres, highest score first (MapTR's
//! post-processing).

use hrmap_core::{ElementClass, MapElement};

/// The official implementation's score threshold before rasterization.
pub const DEFAULT_SCORE_THRESHOLD: f32 = 0.4;

/// A predicted element with its score.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredElement {
    /// Class and points (ego metres).
    pub element: MapElement,
    /// The class probability.
    pub score: f32,
}

/// Decodes `scores [Q, 3]` and `points [Q, P, 2]` (flattened) into elements above `threshold`.
pub fn decode_predictions(scores: &[f32], points: &[f32], threshold: f32) -> Vec<ScoredElement> {
    let q = scores.len() / 3;
    let per = points.len().checked_div(q).unwrap_or(0);
    let mut out = Vec::new();
    for i in 0..q {
        for (k, class) in ElementClass::ALL.into_iter().enumerate() {
            let score = scores[i * 3 + k];
            if score > threshold {
                let pts = points[i * per..(i + 1) * per]
                    .chunks_exact(2)
                    .map(|p| [f64::from(p[0]), f64::from(p[1])])
                    .collect();
                out.push(ScoredElement {
                    element: MapElement::new(class, pts),
                    score,
                });
            }
        }
    }
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_above_the_threshold_in_score_order() {
        let scores = [0.9, 0.1, 0.5, 0.2, 0.41, 0.39];
        let points: Vec<f32> = (0..2 * 20 * 2).map(|v| v as f32).collect();
        let d = decode_predictions(&scores, &points, 0.4);
        let got: Vec<(ElementClass, f32)> = d.iter().map(|e| (e.element.class, e.score)).collect();
        assert_eq!(
            got,
            vec![
                (ElementClass::Divider, 0.9),
                (ElementClass::Boundary, 0.5),
                (ElementClass::PedCrossing, 0.41)
            ]
        );
        assert_eq!(d[2].element.points_ego_m[0], [40.0, 41.0]);
        assert_eq!(d[0].element.points_ego_m.len(), 20);
    }
}
