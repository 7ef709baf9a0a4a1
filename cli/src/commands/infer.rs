//! `hrmap infer`: for each pose, fetch the priors from the server, run HRMapNet in ONNX Runtime
//! and collect the predicted elements; and `hrmap model inspect`.
//!
//! Images: with `--images DIR`, `DIR/images.npy` holds `[Q, N_cam, 3, H, W]` (float32 RGB in
//! `[0, 1]`, or uint8 0-255) and `DIR/ego2img.npy` (optional) `[N_cam, 4, 4]` or
//! `[Q, N_cam, 4, 4]` float32; without `--images` every frame is black images with the default
//! rig's calibration (`onnx::default_rig`), so the predictions rest on the map priors alone.

use std::path::{Path, PathBuf};

use hrmap_core::{Pose2, Priors};
use serde::Serialize;

use crate::error::{CliError, Result};
use crate::formats::npy::{self, Dtype};
use crate::progress::{stderr_is_terminal, Progress};
use hrmap_client::cache::{CacheConfig, TileCache};
use hrmap_client::onnx::{
    CameraFrame, ContractReport, Execution, ModelSpec, OnnxOptions, OnnxPerception,
};
use hrmap_client::MapConnection;

/// The predictions file: `{"frames": [{"pose": [x, y, yaw], "elements": [...]}]}`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Predictions {
    /// One entry per pose, in order.
    pub frames: Vec<FramePredictions>,
}

/// One pose's predictions.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FramePredictions {
    /// `[x, y, yaw]`.
    pub pose: [f64; 3],
    /// Elements, highest score first.
    pub elements: Vec<PredictedElement>,
}

/// One element.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PredictedElement {
    /// `divider`, `ped_crossing` or `boundary`.
    pub class: &'static str,
    /// Probability.
    pub score: f32,
    /// Points in ego metres.
    pub points: Vec<[f64; 2]>,
}

/// What `infer` needs besides the server.
#[derive(Debug, Clone)]
pub struct InferOptions {
    /// The ONNX file.
    pub model: PathBuf,
    /// `--images DIR`, if given.
    pub images: Option<PathBuf>,
    /// Threshold and execution provider.
    pub onnx: OnnxOptions,
}

/// Camera frames for `count` poses from `DIR` (or black frames).
fn frames(dir: Option<&Path>, spec: ModelSpec, count: usize) -> Result<Vec<CameraFrame>> {
    let (n, h, w) = (spec.num_cams, spec.image_h, spec.image_w);
    let Some(dir) = dir else {
        return Ok(vec![CameraFrame::zeros(n, h, w); count]);
    };
    let path = dir.join("images.npy");
    let bad = |reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    };
    let a = npy::read(&path)?;
    if a.shape != [count, n, 3, h, w] {
        return Err(bad(format!(
            "shape {:?}; the model and {count} poses need [{count}, {n}, 3, {h}, {w}]",
            a.shape
        )));
    }
    let images: Vec<f32> = match a.dtype {
        Dtype::F32 => a.to_f32().unwrap_or_default(),
        Dtype::U8 => a.data.iter().map(|&v| f32::from(v) / 255.0).collect(),
        other => return Err(bad(format!("dtype {other:?}; expected float32 or uint8"))),
    };
    let calib_path = dir.join("ego2img.npy");
    let rig: Option<Vec<f32>> = if calib_path.exists() {
        let c = npy::read(&calib_path)?;
        let values = c.to_f32().ok_or_else(|| CliError::BadFile {
            path: calib_path.display().to_string(),
            reason: "dtype must be float32".into(),
        })?;
        if c.shape == [n, 4, 4] {
            Some(values.repeat(count))
        } else if c.shape == [count, n, 4, 4] {
            Some(values)
        } else {
            return Err(CliError::BadFile {
                path: calib_path.display().to_string(),
                reason: format!(
                    "shape {:?}; expected [{n}, 4, 4] or [{count}, {n}, 4, 4]",
                    c.shape
                ),
            });
        }
    } else {
        None
    };
    let per = n * 3 * h * w;
    (0..count)
        .map(|q| {
            let calib = match &rig {
                Some(r) => r[q * n * 16..(q + 1) * n * 16].to_vec(),
                None => hrmap_client::onnx::default_rig(n, h, w),
            };
            CameraFrame::new(n, h, w, images[q * per..(q + 1) * per].to_vec(), calib)
                .map_err(|e| bad(format!("frame {q}: {e}")))
        })
        .collect()
}

/// Runs the model at every pose with the priors the server's map gives there.
pub async fn infer(
    conn: &mut MapConnection,
    map: &str,
    poses: &[Pose2],
    options: &InferOptions,
) -> Result<(Predictions, Option<String>)> {
    let mut model = OnnxPerception::load(&options.model, options.onnx)?;
    let frames = frames(options.images.as_deref(), model.spec(), poses.len())?;
    let info = conn.get_map(map).await?;
    let mut cache = TileCache::new(CacheConfig::default())?;
    cache.add_map(map, info.policy);
    let mut priors = Priors::new(model.spec().prior_cells)?;
    let mut out = Vec::with_capacity(poses.len());
    // A bar on a terminal only: scripts reading stderr see no progress lines.
    let progress = Progress::new("infer", "poses", poses.len() as u64, stderr_is_terminal());
    for (pose, frame) in poses.iter().zip(&frames) {
        cache.refresh(conn, map, pose).await?;
        cache.priors_into(map, pose, &mut priors)?;
        let elements = model
            .predict(frame, &priors)?
            .iter()
            .map(|e| PredictedElement {
                class: e.element.class.name(),
                score: e.score,
                points: e.element.points_ego_m.clone(),
            })
            .collect();
        out.push(FramePredictions {
            pose: [pose.x_m, pose.y_m, pose.yaw_rad],
            elements,
        });
        progress.inc();
    }
    progress.finish();
    Ok((
        Predictions { frames: out },
        model.fallback_reason().map(str::to_owned),
    ))
}

/// `--device cpu|cuda` as an execution choice.
pub fn execution(device: &str) -> Result<Execution> {
    match device {
        "cpu" => Ok(Execution::Cpu),
        "cuda" => Ok(Execution::Cuda { device_id: 0 }),
        other => Err(CliError::Config(format!(
            "--device must be cpu or cuda, got '{other}'"
        ))),
    }
}

/// The model's declared inputs and outputs and its contract problems.
pub fn inspect(model: &Path) -> Result<ContractReport> {
    Ok(OnnxPerception::inspect(model)?)
}
