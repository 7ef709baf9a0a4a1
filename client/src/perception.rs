//! The perception stage the drive loop calls: a frame and its map priors in, vectorized
//! elements (class, polyline in ego metres) out. HRMapNet through ONNX Runtime implements it;
//! so can replays (ground truth, noisy ground truth) and tests.

use hrmap_core::{MapElement, Pose2, Priors};

/// The error a perception stage reports (any error type).
pub type PerceptionError = Box<dyn std::error::Error + Send + Sync>;

/// Online vectorized map perception.
pub trait Perception {
    /// What one frame carries: camera images and calibration for a model, a timestamp for a
    /// replay.
    type Frame;

    /// Predicts the map elements around the ego for `frame`, taken at `pose`, given the
    /// priors retrieved there. Runs on the caller's thread; the drive loop times it.
    fn perceive(
        &mut self,
        frame: &Self::Frame,
        pose: &Pose2,
        priors: &Priors,
    ) -> Result<Vec<MapElement>, PerceptionError>;
}

impl<P: Perception + ?Sized> Perception for Box<P> {
    type Frame = P::Frame;

    fn perceive(
        &mut self,
        frame: &Self::Frame,
        pose: &Pose2,
        priors: &Priors,
    ) -> Result<Vec<MapElement>, PerceptionError> {
        (**self).perceive(frame, pose, priors)
    }
}
