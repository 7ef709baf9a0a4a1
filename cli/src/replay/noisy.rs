//! Noisy perception for replays: the ground truth seen from the vehicle's true pose, with
//! Gaussian point noise, missed elements and false positives; and the localization error of
//! the paper's robustness study, applied to the pose the vehicle believes (which retrieval and
//! upload both use) while perception sees the world from the true pose.

use hrmap_core::{ElementClass, MapElement, Pose2, Priors};
use rand::{Rng as _, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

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

/// The replay's seeded generator (`rand`'s standard generator; a seed gives the same run).
pub type Rng = rand::rngs::StdRng;

/// A generator from a seed.
pub fn seeded(seed: u64) -> Rng {
    Rng::seed_from_u64(seed)
}

/// `sigma` times a standard normal sample.
fn gaussian(rng: &mut Rng, sigma: f64) -> f64 {
    sigma * rng.sample::<f64, _>(StandardNormal)
}

/// The pose a vehicle believes it is at, given its true pose.
pub fn believed_pose(true_pose: &Pose2, noise: &NoiseOptions, rng: &mut Rng) -> Pose2 {
    if noise.sigma_t_m == 0.0 && noise.sigma_r_rad == 0.0 {
        return *true_pose;
    }
    let dx = gaussian(rng, noise.sigma_t_m);
    let dy = gaussian(rng, noise.sigma_t_m);
    let dyaw = gaussian(rng, noise.sigma_r_rad);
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
            rng: seeded(seed),
        }
    }
}

impl NoisyPerception {
    /// From now on the ground truth is `oracle`'s.
    pub fn set_world(&mut self, oracle: OraclePerception) {
        self.oracle = oracle;
    }

    /// The elements seen from `true_pose` with their scores: detections score U(0.5, 1),
    /// false positives U(0.4, 0.8) (a detector whose ranking is informative but imperfect).
    pub fn perceive_scored(&mut self, true_pose: &Pose2) -> Vec<ScoredElement> {
        let seen = self.oracle.elements_at(true_pose);
        let mut out = Vec::with_capacity(seen.len());
        for mut e in seen {
            if self.noise.miss_rate > 0.0 && self.rng.random_bool(self.noise.miss_rate) {
                continue;
            }
            if self.noise.point_sigma_m > 0.0 {
                for p in &mut e.points_ego_m {
                    p[0] += gaussian(&mut self.rng, self.noise.point_sigma_m);
                    p[1] += gaussian(&mut self.rng, self.noise.point_sigma_m);
                }
            }
            let score = self.rng.random_range(0.5f32..1.0);
            out.push(ScoredElement { element: e, score });
        }
        for _ in 0..self.false_positive_count() {
            let class = ElementClass::ALL[self.rng.random_range(0..ElementClass::ALL.len())];
            let (x, y) = (
                self.rng.random_range(-30.0..30.0),
                self.rng.random_range(-15.0..15.0),
            );
            let a = self.rng.random_range(0.0..std::f64::consts::TAU);
            let len: f64 = self.rng.random_range(2.0..8.0);
            let score = self.rng.random_range(0.4f32..0.8);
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

impl NoisyPerception {
    /// The number of false positives in a frame: Poisson with the configured mean.
    fn false_positive_count(&mut self) -> u64 {
        match Poisson::new(self.noise.false_positives) {
            Ok(poisson) => poisson.sample(&mut self.rng) as u64,
            // A mean of 0 (no false positives) is not a Poisson parameter.
            Err(_) => 0,
        }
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

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    /// The false-positive count is Poisson: its variance equals its mean (a floor-plus-one
    /// scheme has the right mean and a variance under 0.25).
    #[test]
    fn false_positive_counts_have_the_poisson_variance() {
        let noise = NoiseOptions {
            false_positives: 2.5,
            ..NoiseOptions::default()
        };
        let mut perception =
            NoisyPerception::new(OraclePerception::new(Arc::new(Vec::new())), noise, 7);
        let pose = Pose2::new(0.0, 0.0, 0.0).unwrap();
        let counts: Vec<f64> = (0..4000)
            .map(|_| perception.perceive_scored(&pose).len() as f64)
            .collect();
        let n = counts.len() as f64;
        let mean = counts.iter().sum::<f64>() / n;
        let var = counts.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (n - 1.0);
        // Standard errors at this n: mean 0.025, variance 0.06.
        assert!((mean - 2.5).abs() < 0.15, "mean {mean}");
        assert!((var - 2.5).abs() < 0.35, "variance {var}");
    }

    #[test]
    fn no_noise_gives_no_false_positives_and_the_true_pose() {
        let mut perception = NoisyPerception::new(
            OraclePerception::new(Arc::new(Vec::new())),
            NoiseOptions::default(),
            1,
        );
        let pose = Pose2::new(3.0, 4.0, 0.5).unwrap();
        assert!(perception.perceive_scored(&pose).is_empty());
        let believed = believed_pose(&pose, &NoiseOptions::default(), &mut seeded(1));
        assert_eq!(believed, pose);
    }
}
