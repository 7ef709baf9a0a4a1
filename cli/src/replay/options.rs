//! What a replay runs with: the fleet, the perception, the noise, the measurements.

use std::path::PathBuf;
use std::time::Duration;

use super::camera::CameraOptions;
use super::change::Change;
use super::noisy::NoiseOptions;
use hrmap_client::onnx::OnnxOptions;
use hrmap_client::upload::UploadStrategy;

/// The Chamfer thresholds of the replay's AP, metres.
pub const AP_THRESHOLDS_M: [f64; 3] = [0.5, 1.0, 1.5];

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Server URL.
    pub server: String,
    /// Map name (created with `policy` when missing).
    pub map: String,
    /// The policy of the map when the replay creates it.
    pub policy: hrmap_core::Policy,
    /// Vehicles driving at once.
    pub vehicles: usize,
    /// Times each vehicle drives its trajectory.
    pub traversals: usize,
    /// Frame period, ns (poses are subsampled to it; 100 ms = 10 Hz).
    pub frame_interval_ns: i64,
    /// Perception noise and localization error (all zero: the oracle). The localization
    /// error applies to model perception too.
    pub noise: NoiseOptions,
    /// An ONNX model to perceive with instead of the noisy ground truth.
    pub model: Option<PathBuf>,
    /// The model's ONNX options.
    pub onnx: OnnxOptions,
    /// The model's camera (None: black frames).
    pub camera: Option<CameraOptions>,
    /// Score every n-th frame of each vehicle with Chamfer AP (0: none).
    pub ap_every: usize,
    /// Measurements of the map while the fleet drives (besides the final one).
    pub checkpoints: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Every vehicle drives every trajectory (see the module docs).
    pub tour: bool,
    /// Vehicle `v` starts `v` times this later (0: all at once).
    pub start_interval: Duration,
    /// How the vehicles upload.
    pub strategy: UploadStrategy,
    /// Drive pass by pass, measuring after each (and maybe change the world); replaces
    /// `traversals`.
    pub passes: Option<PassPlan>,
}

/// A pass-by-pass replay (`--passes N`, `--change SPEC --change-after-pass K`).
#[derive(Debug, Clone, PartialEq)]
pub struct PassPlan {
    /// Passes, each one traversal of every vehicle's route, the next starting once all are
    /// done.
    pub passes: usize,
    /// The world changes after this many passes (None: it never does).
    pub change_after: Option<usize>,
    /// The changes.
    pub changes: Vec<Change>,
    /// An adversarial vehicle driving with the fleet (`--adversary SPEC`).
    pub adversary: Option<super::adversary::Adversary>,
}

impl PassPlan {
    /// Checks that passes are positive and the change falls within them.
    pub fn validate(&self) -> crate::error::Result<()> {
        let bad = |m: String| Err(crate::error::CliError::Config(m));
        if self.passes == 0 {
            return bad("--passes must be at least 1".into());
        }
        if let Some(a) = &self.adversary {
            if a.from_pass > self.passes {
                return bad(format!(
                    "--adversary from-pass={} is after the last of {} passes",
                    a.from_pass, self.passes
                ));
            }
            if !self.changes.is_empty() {
                return bad("--adversary and --change are measured one at a time".into());
            }
        }
        match (self.change_after, self.changes.is_empty()) {
            (Some(k), false) if k >= 1 && k < self.passes => Ok(()),
            (Some(k), false) => bad(format!(
                "--change-after-pass {k} must be in 1..{} (at least one pass before and one after the change)",
                self.passes
            )),
            (None, true) => Ok(()),
            _ => bad("--change and --change-after-pass go together".into()),
        }
    }
}

impl ReplayOptions {
    /// Checks that a camera has a model to feed.
    pub fn check_camera(&self) -> crate::error::Result<()> {
        if self.camera.is_some() && self.model.is_none() {
            return Err(crate::error::CliError::Config(
                "--camera renders frames for a model: it goes with --perception model:FILE.onnx"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Defaults: the recommended policy (`evidence`), 1 vehicle, 1 traversal, 10 Hz, the
    /// oracle, AP on every 5th frame, 20 checkpoints, no progress bar, the vehicles' default
    /// uploads (compact, fused by vote).
    pub fn new(server: impl Into<String>, map: impl Into<String>) -> Self {
        Self {
            server: server.into(),
            map: map.into(),
            policy: hrmap_core::Policy::recommended(),
            vehicles: 1,
            traversals: 1,
            frame_interval_ns: 100_000_000,
            noise: NoiseOptions::default(),
            model: None,
            onnx: OnnxOptions::default(),
            camera: None,
            ap_every: 5,
            checkpoints: 20,
            progress: false,
            tour: false,
            start_interval: Duration::ZERO,
            strategy: UploadStrategy::default(),
            passes: None,
        }
    }
}
