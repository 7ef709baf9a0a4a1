//! Noisy perception for replays: the ground truth seen from the vehicle's true pose, with
//! Gaussian point noise, missed elements and false positives; and the localization error of
//! the paper's robustness study, applied to the pose the vehicle believes (which retrieval and
//! upload both use) while perception sees the world from the true pose.

use hrmap_core::{ElementClass, MapElement, Pose2, Priors};

use super::oracle::OraclePerception;
use crate::error::{CliError, Result};
use hrmap_client::onnx::ScoredElement;
use hrmap_client::{Perception, PerceptionError};

/// The noise of a noisy replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseOptions {
    /// Standard deviation of each point's x and y, metres.
    pub point_sigma_m: f64,
    /// Probability that an element is missed in a frame.
    pub miss_rate: f64,
    /// Mean number of false-positive elements per frame (short random segments).
    pub false_positives: f64,
    /// Localization error: standard deviation of the believed x and y, metres.
    pub sigma_t_m: f64,
    /// Localization error: standard deviation of the believed yaw, radians.
    pub sigma_r_rad: f64,
    /// Seed of the generator (each vehicle derives its own).
    pub seed: u64,
}

impl Default for NoiseOptions {
    /// No noise at all (the oracle).
    fn default() -> Self {
        Self {
            point_sigma_m: 0.0,
            miss_rate: 0.0,
            false_positives: 0.0,
            sigma_t_m: 0.0,
            sigma_r_rad: 0.0,
            seed: 1,
        }
    }
}

impl NoiseOptions {
    /// Whether there is no noise at all (the oracle; the seed does not matter).
    pub fn is_oracle(&self) -> bool {
        *self
            == Self {
                seed: self.seed,
                ..Self::default()
            }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let finite_nonneg = [
            self.point_sigma_m,
            self.false_positives,
            self.sigma_t_m,
            self.sigma_r_rad,
        ]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0);
        if !finite_nonneg || !(0.0..=1.0).contains(&self.miss_rate) {
            return Err(CliError::Config(
                "noise: sigmas and false positives must be finite and >= 0, the miss rate in [0, 1]".into(),
            ));
        }
        Ok(())
    }
}

/// A small deterministic generator (xorshift64*) with Gaussian samples.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// Seeded.
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The pose a vehicle believes it is at, given its true pose.
pub fn believed_pose(true_pose: &Pose2, noise: &NoiseOptions, rng: &mut Rng) -> Pose2 {
    if noise.sigma_t_m == 0.0 && noise.sigma_r_rad == 0.0 {
        return *true_pose;
    }
    let dx = noise.sigma_t_m * rng.normal();
    let dy = noise.sigma_t_m * rng.normal();
    let dyaw = noise.sigma_r_rad * rng.normal();
    Pose2::new(
        true_pose.x_m + dx,
        true_pose.y_m + dy,
        true_pose.yaw_rad + dyaw,
    )
    .unwrap_or(*true_pose)
}

/// Perception with noise; its frame is the vehicle's true pose.
pub struct NoisyPerception {
    oracle: OraclePerception,
    noise: NoiseOptions,
    rng: Rng,
}

impl NoisyPerception {
    /// Noise on what `oracle` sees.
    pub fn new(oracle: OraclePerception, noise: NoiseOptions, seed: u64) -> Self {
        Self {
            oracle,
            noise,
            rng: Rng::new(seed),
        }
    }
}

impl NoisyPerception {
    /// The elements seen from `true_pose` with their scores: detections score U(0.5, 1),
    /// false positives U(0.4, 0.8) (a detector whose ranking is informative but imperfect).
    pub fn perceive_scored(&mut self, true_pose: &Pose2) -> Vec<ScoredElement> {
        let seen = self.oracle.elements_at(true_pose);
        let mut out = Vec::with_capacity(seen.len());
        for mut e in seen {
            if self.noise.miss_rate > 0.0 && self.rng.uniform() < self.noise.miss_rate {
                continue;
            }
            if self.noise.point_sigma_m > 0.0 {
                for p in &mut e.points_ego_m {
                    p[0] += self.noise.point_sigma_m * self.rng.normal();
                    p[1] += self.noise.point_sigma_m * self.rng.normal();
                }
            }
            let score = (0.5 + 0.5 * self.rng.uniform()) as f32;
            out.push(ScoredElement { element: e, score });
        }
        // Poisson-ish count of false positives: floor(mean) plus one with the remainder.
        let mean = self.noise.false_positives;
        let count = mean.floor() as usize + usize::from(self.rng.uniform() < mean.fract());
        for _ in 0..count {
            let class = ElementClass::ALL[(self.rng.uniform() * 3.0) as usize % 3];
            let (x, y) = (
                self.rng.uniform() * 60.0 - 30.0,
                self.rng.uniform() * 30.0 - 15.0,
            );
            let a = self.rng.uniform() * std::f64::consts::TAU;
            let len = 2.0 + self.rng.uniform() * 6.0;
            let score = (0.4 + 0.4 * self.rng.uniform()) as f32;
            out.push(ScoredElement {
                element: MapElement::new(
                    class,
                    vec![[x, y], [x + len * a.cos(), y + len * a.sin()]],
                ),
                score,
            });
        }
        out
    }
}

impl Perception for NoisyPerception {
    type Frame = Pose2;

    fn perceive(
        &mut self,
        true_pose: &Pose2,
        _believed: &Pose2,
        _priors: &Priors,
    ) -> std::result::Result<Vec<MapElement>, PerceptionError> {
        Ok(self
            .perceive_scored(true_pose)
            .into_iter()
            .map(|s| s.element)
            .collect())
    }
}
