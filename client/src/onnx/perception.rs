//! [`OnnxPerception`]: HRMapNet exported to ONNX as the client's [`Perception`]. The contract
//! is checked at load; the map-prior inputs are packed into buffers allocated once; the image
//! and prior tensors are passed to ONNX Runtime as views of those buffers (no per-frame copies
//! or allocations of the big tensors); the outputs are decoded with the score threshold.

use std::path::Path;
use std::time::{Duration, Instant};

use hrmap_core::{MapElement, Pose2, Priors, CHANNELS, LOCAL_LEN, QUERY_CELLS};
use ort::session::builder::SessionBuilder;
use ort::session::Session;
use ort::value::TensorRef;

use super::contract::{check_contract, ContractReport};
use super::decode::{decode_predictions, ScoredElement, DEFAULT_SCORE_THRESHOLD};
use super::frame::CameraFrame;
use super::runtime::environment;
use crate::error::{ClientError, Result};
use crate::perception::{Perception, PerceptionError};

/// Where the model runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Execution {
    /// ONNX Runtime's CPU execution provider.
    Cpu,
    /// The CUDA execution provider on this device, falling back to CPU (with the reason
    /// logged and kept in [`OnnxPerception::fallback_reason`]) when it cannot be registered.
    Cuda {
        /// GPU index.
        device_id: i32,
    },
}

/// How to load and run the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnnxOptions {
    /// Keep (instance, class) pairs scoring above this.
    pub score_threshold: f32,
    /// CPU or CUDA.
    pub execution: Execution,
    /// ONNX Runtime's intra-op threads (None: its default).
    pub intra_threads: Option<usize>,
}

impl Default for OnnxOptions {
    /// Threshold 0.4, CPU, ONNX Runtime's default threads.
    fn default() -> Self {
        Self {
            score_threshold: DEFAULT_SCORE_THRESHOLD,
            execution: Execution::Cpu,
            intra_threads: None,
        }
    }
}

/// The sizes a model file fixes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelSpec {
    /// Cameras.
    pub num_cams: usize,
    /// Image height, pixels.
    pub image_h: usize,
    /// Image width, pixels.
    pub image_w: usize,
    /// Prior cells K.
    pub prior_cells: usize,
}

/// Time of the model stages of the last frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OnnxTimings {
    /// Packing the priors into the input buffers.
    pub pack: Duration,
    /// `Session::run`.
    pub inference: Duration,
    /// Copying out and decoding the outputs.
    pub decode: Duration,
}

/// HRMapNet in ONNX Runtime.
pub struct OnnxPerception {
    session: Session,
    spec: ModelSpec,
    report: ContractReport,
    threshold: f32,
    provider: &'static str,
    fallback_reason: Option<String>,
    local_map: Vec<f32>,
    prior_pos: Vec<i64>,
    prior_label: Vec<f32>,
    prior_mask: Vec<bool>,
    scores: Vec<f32>,
    points: Vec<f32>,
    last: Vec<ScoredElement>,
    timings: OnnxTimings,
}

fn runtime_err(what: &str) -> impl Fn(ort::Error) -> ClientError + '_ {
    move |e| ClientError::Runtime(format!("{what}: {e}"))
}

/// Registers CUDA or says why not; returns the provider that will run and the reason for a
/// fallback.
fn select_provider(
    builder: &mut SessionBuilder,
    execution: Execution,
) -> (&'static str, Option<String>) {
    match execution {
        Execution::Cpu => ("CPU", None),
        Execution::Cuda { device_id } => match register_cuda(builder, device_id) {
            Ok(()) => ("CUDA", None),
            Err(reason) => {
                let reason =
                    format!("CUDA execution provider unavailable, running on CPU: {reason}");
                tracing::warn!("{reason}");
                ("CPU", Some(reason))
            }
        },
    }
}

#[cfg(feature = "cuda")]
fn register_cuda(builder: &mut SessionBuilder, device_id: i32) -> std::result::Result<(), String> {
    use ort::ep::{ExecutionProvider, CUDA};
    match CUDA::is_available() {
        Ok(true) => CUDA::default()
            .with_device_id(device_id)
            .register(builder)
            .map_err(|e| format!("registering it failed (are the CUDA and cuDNN libraries on the library path?): {e}")),
        Ok(false) => Err("this ONNX Runtime library was built without CUDA (the CPU `onnxruntime` wheel; \
                          use the `onnxruntime-gpu` wheel's library)"
            .into()),
        Err(e) => Err(format!("cannot query the execution providers: {e}")),
    }
}

#[cfg(not(feature = "cuda"))]
fn register_cuda(_: &mut SessionBuilder, _: i32) -> std::result::Result<(), String> {
    Err("hrmap-client was built without its `cuda` feature".into())
}

impl OnnxPerception {
    /// Loads `path`, checks the contract (every mismatch reported at once) and prepares the
    /// buffers.
    pub fn load(path: &Path, options: OnnxOptions) -> Result<Self> {
        if !(options.score_threshold.is_finite() && (0.0..1.0).contains(&options.score_threshold)) {
            return Err(ClientError::Config(format!(
                "score threshold must be in [0, 1), got {}",
                options.score_threshold
            )));
        }
        let (session, provider, fallback_reason) = open(path, options)?;
        let report = check_contract(&session);
        if !report.problems.is_empty() {
            return Err(ClientError::Contract {
                path: path.display().to_string(),
                problems: report.problems,
            });
        }
        let fixed = |name: &str| -> Result<usize> {
            match report.size(name) {
                Some(v) if v > 0 => Ok(v as usize),
                _ => Err(ClientError::Contract {
                    path: path.display().to_string(),
                    problems: vec![format!("dimension {name} must be fixed in the file")],
                }),
            }
        };
        let spec = ModelSpec {
            num_cams: fixed("N_cam")?,
            image_h: fixed("H")?,
            image_w: fixed("W")?,
            prior_cells: report.size("K").map_or(QUERY_CELLS, |k| k as usize),
        };
        let k = spec.prior_cells;
        Ok(Self {
            session,
            spec,
            report,
            threshold: options.score_threshold,
            provider,
            fallback_reason,
            local_map: vec![0.0; LOCAL_LEN],
            prior_pos: vec![-1; k],
            prior_label: vec![0.0; k * CHANNELS],
            prior_mask: vec![false; k],
            scores: Vec::new(),
            points: Vec::new(),
            last: Vec::new(),
            timings: OnnxTimings::default(),
        })
    }

    /// Loads `path` and reports what it declares and how it compares with the contract, without
    /// failing on a mismatch (for `hrmap model inspect`).
    pub fn inspect(path: &Path) -> Result<ContractReport> {
        let (session, _, _) = open(path, OnnxOptions::default())?;
        Ok(check_contract(&session))
    }

    /// The sizes the file fixes.
    pub fn spec(&self) -> ModelSpec {
        self.spec
    }

    /// The contract report of the loaded file (no problems).
    pub fn report(&self) -> &ContractReport {
        &self.report
    }

    /// `"CUDA"` or `"CPU"`.
    pub fn provider(&self) -> &'static str {
        self.provider
    }

    /// Why CUDA was asked for but the model runs on CPU.
    pub fn fallback_reason(&self) -> Option<&str> {
        self.fallback_reason.as_deref()
    }

    /// Timings of the last frame.
    pub fn timings(&self) -> OnnxTimings {
        self.timings
    }

    /// Raw outputs of the last run: `scores [Q, 3]`, `points [Q, 20, 2]`.
    pub fn raw_outputs(&self) -> (&[f32], &[f32]) {
        (&self.scores, &self.points)
    }

    /// Runs the model on a frame and its priors; returns the decoded elements (highest score
    /// first).
    pub fn predict(&mut self, frame: &CameraFrame, priors: &Priors) -> Result<&[ScoredElement]> {
        let t = Instant::now();
        self.pack(priors)?;
        let pack = t.elapsed();
        self.run_frame(frame)?;
        self.timings.pack = pack;
        Ok(&self.last)
    }

    fn pack(&mut self, priors: &Priors) -> Result<()> {
        let q = &priors.query;
        if q.capacity() != self.spec.prior_cells {
            return Err(ClientError::Config(format!(
                "the priors hold {} query cells; the model takes K = {}",
                q.capacity(),
                self.spec.prior_cells
            )));
        }
        for (d, &s) in self.local_map.iter_mut().zip(priors.local.as_slice()) {
            *d = f32::from(s);
        }
        self.prior_pos.copy_from_slice(q.cells());
        for (d, &s) in self.prior_label.iter_mut().zip(q.labels()) {
            *d = f32::from(s);
        }
        self.prior_mask.copy_from_slice(q.mask());
        Ok(())
    }

    fn run_frame(&mut self, frame: &CameraFrame) -> Result<()> {
        let s = self.spec;
        if (frame.num_cams, frame.image_h, frame.image_w) != (s.num_cams, s.image_h, s.image_w) {
            return Err(ClientError::Config(format!(
                "the frame has {} cameras of {}x{}; the model takes {} of {}x{}",
                frame.num_cams, frame.image_h, frame.image_w, s.num_cams, s.image_h, s.image_w
            )));
        }
        let t = Instant::now();
        let k = s.prior_cells;
        let inputs = ort::inputs![
            "images" => TensorRef::from_array_view(([1, s.num_cams, 3, s.image_h, s.image_w], frame.images.as_slice())).map_err(runtime_err("images"))?,
            "ego2img" => TensorRef::from_array_view(([1, s.num_cams, 4, 4], frame.ego2img.as_slice())).map_err(runtime_err("ego2img"))?,
            "local_map" => TensorRef::from_array_view(([1, 3, 200, 100], self.local_map.as_slice())).map_err(runtime_err("local_map"))?,
            "prior_pos" => TensorRef::from_array_view(([1, k], self.prior_pos.as_slice())).map_err(runtime_err("prior_pos"))?,
            "prior_label" => TensorRef::from_array_view(([1, k, 3], self.prior_label.as_slice())).map_err(runtime_err("prior_label"))?,
            "prior_mask" => TensorRef::from_array_view(([1, k], self.prior_mask.as_slice())).map_err(runtime_err("prior_mask"))?,
        ];
        let outputs = self.session.run(inputs).map_err(runtime_err("inference"))?;
        let inference = t.elapsed();
        let t = Instant::now();
        let (_, scores) = outputs["scores"]
            .try_extract_tensor::<f32>()
            .map_err(runtime_err("scores"))?;
        let (_, points) = outputs["points"]
            .try_extract_tensor::<f32>()
            .map_err(runtime_err("points"))?;
        self.scores.clear();
        self.scores.extend_from_slice(scores);
        self.points.clear();
        self.points.extend_from_slice(points);
        drop(outputs);
        self.last = decode_predictions(&self.scores, &self.points, self.threshold);
        self.timings = OnnxTimings {
            pack: Duration::ZERO,
            inference,
            decode: t.elapsed(),
        };
        Ok(())
    }

    /// Runs the model on raw input tensors (for parity checks against other runtimes).
    pub fn run_raw(
        &mut self,
        frame: &CameraFrame,
        local_map: &[f32],
        prior_pos: &[i64],
        prior_label: &[f32],
        prior_mask: &[bool],
    ) -> Result<(&[f32], &[f32])> {
        let k = self.spec.prior_cells;
        if local_map.len() != LOCAL_LEN
            || prior_pos.len() != k
            || prior_label.len() != 3 * k
            || prior_mask.len() != k
        {
            return Err(ClientError::Config(
                "raw prior tensors of the wrong size".into(),
            ));
        }
        self.local_map.copy_from_slice(local_map);
        self.prior_pos.copy_from_slice(prior_pos);
        self.prior_label.copy_from_slice(prior_label);
        self.prior_mask.copy_from_slice(prior_mask);
        self.run_frame(frame)?;
        Ok((&self.scores, &self.points))
    }
}

fn open(path: &Path, options: OnnxOptions) -> Result<(Session, &'static str, Option<String>)> {
    if !path.is_file() {
        return Err(ClientError::Io {
            path: path.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such model file"),
        });
    }
    let env = environment()?;
    let mut builder = Session::builder(env).map_err(runtime_err("session options"))?;
    if let Some(n) = options.intra_threads {
        builder = builder
            .with_intra_threads(n)
            .map_err(|e| ClientError::Runtime(format!("threads: {e}")))?;
    }
    let (provider, fallback) = select_provider(&mut builder, options.execution);
    let session = builder
        .commit_from_file(path)
        .map_err(|e| ClientError::ModelLoad {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
    Ok((session, provider, fallback))
}

impl std::fmt::Debug for OnnxPerception {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPerception")
            .field("spec", &self.spec)
            .field("provider", &self.provider)
            .field("threshold", &self.threshold)
            .finish_non_exhaustive()
    }
}

impl Perception for OnnxPerception {
    type Frame = CameraFrame;

    fn perceive(
        &mut self,
        frame: &CameraFrame,
        _pose: &Pose2,
        priors: &Priors,
    ) -> std::result::Result<Vec<MapElement>, PerceptionError> {
        let elements = self.predict(frame, priors).map_err(Box::new)?;
        Ok(elements.iter().map(|e| e.element.clone()).collect())
    }
}
