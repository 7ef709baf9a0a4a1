//! `hrmap eval`: Chamfer AP (MapTR's protocol, `hrmap_core::chamfer_ap`) of a frames file.
//!
//! Input: `{"classes": [NAME, ...], "thresholds_m": [0.5, 1.0, 1.5], "frames": [{"frame_id":
//! ..., "gt": [{"class_id": I, "points": [[x, y], ...]}], "pred": [{"class_id": I, "score": S,
//! "points": [[x, y], ...]}]}]}` (`thresholds_m` defaults to 0.5 / 1.0 / 1.5; other keys are
//! ignored). Output: `{"ap": {CLASS: {"0.5": AP, ...}}, "mAP": M, "classes": [...],
//! "thresholds_m": [...], "frames": N, "num_gt": {CLASS: N}, "num_pred": {CLASS: N}}`.

use std::path::Path;

use hrmap_core::{chamfer_ap, EvalFrame, EvalGt, EvalPred};
use serde::Deserialize;
use serde_json::{json, Map, Value};

use crate::error::{CliError, Result};

#[derive(Deserialize)]
struct Input {
    classes: Vec<String>,
    #[serde(default = "default_thresholds")]
    thresholds_m: Vec<f64>,
    frames: Vec<FrameIn>,
}

fn default_thresholds() -> Vec<f64> {
    vec![0.5, 1.0, 1.5]
}

#[derive(Deserialize)]
struct FrameIn {
    #[serde(default)]
    gt: Vec<GtIn>,
    #[serde(default)]
    pred: Vec<PredIn>,
}

#[derive(Deserialize)]
struct GtIn {
    class_id: usize,
    points: Vec<[f64; 2]>,
}

#[derive(Deserialize)]
struct PredIn {
    class_id: usize,
    score: f64,
    points: Vec<[f64; 2]>,
}

/// Evaluates the JSON text of a frames file (`path` names it in errors) into the report.
pub fn evaluate(path: &Path, text: &str) -> Result<Value> {
    let bad = |reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    };
    let input: Input = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    let frames: Vec<EvalFrame> = input
        .frames
        .into_iter()
        .map(|f| EvalFrame {
            gt: f
                .gt
                .into_iter()
                .map(|g| EvalGt {
                    class_id: g.class_id,
                    points: g.points,
                })
                .collect(),
            pred: f
                .pred
                .into_iter()
                .map(|p| EvalPred {
                    class_id: p.class_id,
                    score: p.score,
                    points: p.points,
                })
                .collect(),
        })
        .collect();
    let report = chamfer_ap(&frames, input.classes.len(), &input.thresholds_m)
        .map_err(|e| bad(e.to_string()))?;
    let mut ap = Map::new();
    let mut num_gt = Map::new();
    let mut num_pred = Map::new();
    for (k, name) in input.classes.iter().enumerate() {
        let per: Map<String, Value> = input
            .thresholds_m
            .iter()
            .zip(&report.ap[k])
            .map(|(t, a)| (format!("{t:?}"), json!(a)))
            .collect();
        ap.insert(name.clone(), Value::Object(per));
        num_gt.insert(name.clone(), json!(report.num_gt[k]));
        num_pred.insert(name.clone(), json!(report.num_pred[k]));
    }
    Ok(json!({
        "ap": ap,
        "mAP": report.mean_ap,
        "classes": input.classes,
        "thresholds_m": input.thresholds_m,
        "frames": frames.len(),
        "num_gt": num_gt,
        "num_pred": num_pred,
    }))
}

/// Reads `input`, evaluates, writes the report to `out`; returns it.
pub fn eval_file(input: &Path, out: &Path) -> Result<Value> {
    let text = crate::error::read_text(input)?;
    let report = evaluate(input, &text)?;
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(out, json).map_err(|source| CliError::Io {
        path: out.display().to_string(),
        source,
    })?;
    Ok(report)
}
