//! The perception a replay vehicle runs, chosen by `--perception`: the oracle / noisy
//! ground truth, or HRMapNet through ONNX Runtime (`model:FILE.onnx`). Its frame is the
//! vehicle's true pose; it keeps the scored elements of the last frame for Chamfer AP.
//!
//! A model sees what the vehicle's camera renders at its true pose (`--camera render:PRESET`,
//! [`super::camera`]); without a camera it sees zero images through the default rig
//! (`CameraFrame::zeros`), so its predictions come from the priors alone.

use hrmap_core::{MapElement, Pose2, Priors};

use std::time::Duration;

use super::camera::VehicleCamera;
use super::noisy::NoisyPerception;
use hrmap_client::onnx::{CameraFrame, OnnxPerception, ScoredElement};
use hrmap_client::{Perception, PerceptionError};

/// A replay vehicle's perception.
pub enum ReplayPerception {
    /// Ground truth, with noise (all zero: the oracle).
    Noisy(Box<NoisyPerception>),
    /// The ONNX model on rendered frames, or on a zero frame without a camera.
    Model {
        /// The model.
        model: Box<OnnxPerception>,
        /// The frame it sees without a camera.
        frame: CameraFrame,
        /// The camera rendering each frame.
        camera: Option<Box<VehicleCamera>>,
        /// Time spent in inference.
        inference: Duration,
    },
}

/// A perception plus the scored elements of its last frame.
pub struct Scored {
    inner: ReplayPerception,
    last: Vec<ScoredElement>,
}

impl Scored {
    /// Wraps a perception.
    pub fn new(inner: ReplayPerception) -> Self {
        Self {
            inner,
            last: Vec::new(),
        }
    }

    /// The scored elements of the last frame (ego frame of the believed pose).
    pub fn last(&self) -> &[ScoredElement] {
        &self.last
    }

    /// Time spent rendering and in inference so far.
    pub fn times(&self) -> (Duration, Duration) {
        self.inner.times()
    }

    /// The perception it wraps.
    pub fn into_inner(self) -> ReplayPerception {
        self.inner
    }

    /// A new pass begins (the correlated noise draws its per-pass errors).
    pub fn start_pass(&mut self, pass: u64) {
        if let ReplayPerception::Noisy(p) = &mut self.inner {
            p.start_pass(pass);
        }
    }
}

impl ReplayPerception {
    /// From now on the ground truth is `world` (a stale-map replay's changed world); a model
    /// has no ground truth to change.
    pub fn set_world(
        &mut self,
        world: &super::oracle::OraclePerception,
    ) -> crate::error::Result<()> {
        match self {
            Self::Noisy(p) => p.set_world(world.clone()),
            Self::Model {
                camera: Some(c), ..
            } => c.set_world(world.elements())?,
            Self::Model { .. } => {}
        }
        Ok(())
    }

    /// Time spent rendering and in inference (zero for ground-truth perception).
    pub fn times(&self) -> (Duration, Duration) {
        match self {
            Self::Model {
                camera, inference, ..
            } => (
                camera.as_ref().map_or(Duration::ZERO, |c| c.render_time),
                *inference,
            ),
            Self::Noisy(_) => (Duration::ZERO, Duration::ZERO),
        }
    }
}

impl Perception for Scored {
    type Frame = Pose2;

    fn perceive(
        &mut self,
        true_pose: &Pose2,
        _believed: &Pose2,
        priors: &Priors,
    ) -> Result<Vec<MapElement>, PerceptionError> {
        self.last = match &mut self.inner {
            ReplayPerception::Noisy(p) => p.perceive_scored(true_pose),
            ReplayPerception::Model {
                model,
                frame,
                camera,
                inference,
            } => {
                let rendered = match camera {
                    Some(c) => Some(c.frame(true_pose).map_err(Box::new)?),
                    None => None,
                };
                let frame = rendered.as_ref().unwrap_or(frame);
                let start = std::time::Instant::now();
                let mut run = || model.predict(frame, priors).map(<[_]>::to_vec);
                // Inference is CPU-bound: on a multi-threaded runtime, let it move the other
                // tasks off this thread.
                let multi = tokio::runtime::Handle::try_current().is_ok_and(|h| {
                    h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread
                });
                let out = if multi {
                    tokio::task::block_in_place(run)
                } else {
                    run()
                };
                *inference += start.elapsed();
                out.map_err(Box::new)?
            }
        };
        Ok(self.last.iter().map(|s| s.element.clone()).collect())
    }
}
