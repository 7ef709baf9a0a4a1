//! Noisy perception for replays: the ground truth seen from the vehicle's true pose, with
//! Gaussian point noise, missed elements and false positives; and the localization error of
//! the paper's robustness study, applied to the pose the vehicle believes (which retrieval and
//! upload both use) while perception sees the world from the true pose.
//!
//! Errors are independent per frame by default. With [`NoiseOptions::correlated`] they last,
//! as real ones do: an element is missed for a whole pass (with probability `miss_rate` per
//! vehicle, pass and element), a false positive stays where it appeared in the map for
//! `fp_frames` frames (`false_positives` is then the mean number seen per frame), and the
//! believed pose carries a per-pass bias (`loc_bias_m`, `loc_bias_rad`) plus a slow random
//! walk (`loc_walk_m` per frame, pulled back with a 10 s time constant) on top of the
//! per-frame `sigma_t_m` / `sigma_r_rad`.

use hrmap_core::{ElementClass, MapElement, MapFrameElement, Pose2, Priors};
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
    /// Errors that last (see the module docs) instead of independent per frame.
    pub correlated: bool,
    /// Correlated: standard deviation of the per-pass position bias, metres.
    pub loc_bias_m: f64,
    /// Correlated: standard deviation of the per-pass yaw bias, radians.
    pub loc_bias_rad: f64,
    /// Correlated: standard deviation of the position random walk's step per frame, metres.
    pub loc_walk_m: f64,
    /// Correlated: frames a false positive lasts (>= 1).
    pub fp_frames: u32,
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
            correlated: false,
            loc_bias_m: 0.0,
            loc_bias_rad: 0.0,
            loc_walk_m: 0.0,
            fp_frames: 30,
        }
    }
}

impl NoiseOptions {
    /// Whether there is no noise at all (the oracle; the seed, the noise model and the false
    /// positives' lifetime do not matter).
    pub fn is_oracle(&self) -> bool {
        *self
            == Self {
                seed: self.seed,
                correlated: self.correlated,
                fp_frames: self.fp_frames,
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
            self.loc_bias_m,
            self.loc_bias_rad,
            self.loc_walk_m,
        ]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0);
        if !finite_nonneg || !(0.0..=1.0).contains(&self.miss_rate) {
            return Err(CliError::Config(
                "noise: sigmas, biases and false positives must be finite and >= 0, the miss rate in [0, 1]".into(),
            ));
        }
        if self.fp_frames == 0 {
            return Err(CliError::Config(
                "noise: a false positive lasts at least 1 frame".into(),
            ));
        }
        let correlated_only =
            self.loc_bias_m > 0.0 || self.loc_bias_rad > 0.0 || self.loc_walk_m > 0.0;
        if correlated_only && !self.correlated {
            return Err(CliError::Config(
                "noise: localization bias and walk need the correlated noise model".into(),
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

/// Frames of the localization walk's time constant (10 s at 10 Hz).
const WALK_FRAMES: f64 = 100.0;

/// A vehicle's localization error over its drive: per-frame noise, and with the correlated
/// model a per-pass bias and a slow random walk.
pub struct LocalizationError {
    noise: NoiseOptions,
    bias: (f64, f64, f64),
    walk: (f64, f64),
}

impl LocalizationError {
    /// No error yet; [`Self::start_pass`] draws the first pass's bias.
    pub fn new(noise: NoiseOptions) -> Self {
        Self {
            noise,
            bias: (0.0, 0.0, 0.0),
            walk: (0.0, 0.0),
        }
    }

    /// A new pass: a new bias, the walk restarted.
    pub fn start_pass(&mut self, rng: &mut Rng) {
        if self.noise.correlated {
            self.bias = (
                gaussian(rng, self.noise.loc_bias_m),
                gaussian(rng, self.noise.loc_bias_m),
                gaussian(rng, self.noise.loc_bias_rad),
            );
            self.walk = (0.0, 0.0);
        }
    }

    /// The pose the vehicle believes it is at this frame.
    pub fn believed(&mut self, true_pose: &Pose2, rng: &mut Rng) -> Pose2 {
        let white = believed_pose(true_pose, &self.noise, rng);
        if !self.noise.correlated {
            return white;
        }
        let keep = 1.0 - 1.0 / WALK_FRAMES;
        self.walk = (
            self.walk.0 * keep + gaussian(rng, self.noise.loc_walk_m),
            self.walk.1 * keep + gaussian(rng, self.noise.loc_walk_m),
        );
        Pose2::new(
            white.x_m + self.bias.0 + self.walk.0,
            white.y_m + self.bias.1 + self.walk.1,
            white.yaw_rad + self.bias.2,
        )
        .unwrap_or(white)
    }
}

/// A false positive of the correlated model: where it is in the map, and frames left.
struct LastingFalsePositive {
    element: MapFrameElement,
    score: f32,
    frames_left: u32,
}

/// Perception with noise; its frame is the vehicle's true pose.
pub struct NoisyPerception {
    oracle: OraclePerception,
    noise: NoiseOptions,
    rng: Rng,
    /// The seed the per-pass misses derive from.
    seed: u64,
    /// The pass being driven (correlated misses are drawn per pass).
    pass: u64,
    /// The correlated model's false positives alive.
    lasting: Vec<LastingFalsePositive>,
}

impl NoisyPerception {
    /// Noise on what `oracle` sees.
    pub fn new(oracle: OraclePerception, noise: NoiseOptions, seed: u64) -> Self {
        Self {
            oracle,
            noise,
            rng: seeded(seed),
            seed,
            pass: 0,
            lasting: Vec::new(),
        }
    }

    /// A new pass: the correlated model draws which elements this pass misses afresh, and its
    /// false positives are gone.
    pub fn start_pass(&mut self, pass: u64) {
        self.pass = pass;
        self.lasting.clear();
    }

    /// Whether the correlated model misses element `index` for the whole of this pass.
    fn missed_this_pass(&self, index: usize) -> bool {
        let mut rng = seeded(
            self.seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(self.pass.wrapping_mul(0xBF58_476D_1CE4_E5B9))
                .wrapping_add(index as u64),
        );
        rng.random_bool(self.noise.miss_rate)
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
        let seen = self.oracle.elements_at_indexed(true_pose);
        let mut out = Vec::with_capacity(seen.len());
        for (index, mut e) in seen {
            let missed = self.noise.miss_rate > 0.0
                && if self.noise.correlated {
                    self.missed_this_pass(index)
                } else {
                    self.rng.random_bool(self.noise.miss_rate)
                };
            if missed {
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
        let lifetime = if self.noise.correlated {
            self.noise.fp_frames
        } else {
            1
        };
        for _ in 0..self.false_positive_count(f64::from(lifetime)) {
            let class = ElementClass::ALL[self.rng.random_range(0..ElementClass::ALL.len())];
            let (x, y) = (
                self.rng.random_range(-30.0..30.0),
                self.rng.random_range(-15.0..15.0),
            );
            let a = self.rng.random_range(0.0..std::f64::consts::TAU);
            let len: f64 = self.rng.random_range(2.0..8.0);
            let score = self.rng.random_range(0.4f32..0.8);
            let ego = vec![[x, y], [x + len * a.cos(), y + len * a.sin()]];
            if !self.noise.correlated {
                out.push(ScoredElement {
                    element: MapElement::new(class, ego),
                    score,
                });
                continue;
            }
            let points_map_m = ego
                .iter()
                .map(|p| {
                    let (mx, my) = true_pose.ego_to_map(p[0], p[1]);
                    [mx, my]
                })
                .collect();
            self.lasting.push(LastingFalsePositive {
                element: MapFrameElement {
                    class,
                    points_map_m,
                },
                score,
                frames_left: lifetime,
            });
        }
        // Every false positive alive is seen from where the vehicle is now.
        for fp in &mut self.lasting {
            out.push(ScoredElement {
                element: MapElement::new(
                    fp.element.class,
                    true_pose.points_map_to_ego(&fp.element.points_map_m),
                ),
                score: fp.score,
            });
            fp.frames_left -= 1;
        }
        self.lasting.retain(|fp| fp.frames_left > 0);
        out
    }
}

impl NoisyPerception {
    /// The number of false positives appearing in a frame: Poisson with the configured mean
    /// over their lifetime in frames (so that as many are seen per frame on average).
    fn false_positive_count(&mut self, lifetime: f64) -> u64 {
        match Poisson::new(self.noise.false_positives / lifetime) {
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

    fn lines(n: usize) -> OraclePerception {
        OraclePerception::new(Arc::new(
            (0..n)
                .map(|k| MapFrameElement {
                    class: ElementClass::Divider,
                    points_map_m: vec![[-20.0, k as f64 - 10.0], [20.0, k as f64 - 10.0]],
                })
                .collect(),
        ))
    }

    #[test]
    fn correlated_misses_last_a_pass_and_are_drawn_again_for_the_next() {
        let noise = NoiseOptions {
            miss_rate: 0.5,
            correlated: true,
            ..NoiseOptions::default()
        };
        let mut p = NoisyPerception::new(lines(20), noise, 3);
        let pose = Pose2::new(0.0, 0.0, 0.0).unwrap();
        let seen = |p: &mut NoisyPerception| -> Vec<Vec<[f64; 2]>> {
            p.perceive_scored(&pose)
                .into_iter()
                .map(|s| s.element.points_ego_m)
                .collect()
        };
        p.start_pass(0);
        let first = seen(&mut p);
        assert!(!first.is_empty() && first.len() < 20, "{}", first.len());
        for _ in 0..10 {
            assert_eq!(seen(&mut p), first);
        }
        let others: Vec<_> = (1..6)
            .map(|pass| {
                p.start_pass(pass);
                seen(&mut p)
            })
            .collect();
        assert!(others.iter().any(|o| *o != first));
    }

    #[test]
    fn correlated_false_positives_stay_put_in_the_map_for_their_lifetime() {
        let noise = NoiseOptions {
            false_positives: 2.0,
            correlated: true,
            fp_frames: 20,
            ..NoiseOptions::default()
        };
        let mut p = NoisyPerception::new(lines(0), noise, 5);
        p.start_pass(0);
        let mut counts = Vec::new();
        let mut first_seen: Option<(f64, [f64; 2])> = None;
        for n in 0..2000 {
            // The vehicle moves 0.4 m a frame along x.
            let pose = Pose2::new(0.4 * n as f64, 0.0, 0.0).unwrap();
            let out = p.perceive_scored(&pose);
            counts.push(out.len() as f64);
            if let (None, Some(e)) = (first_seen, out.first()) {
                let (x, y) =
                    pose.ego_to_map(e.element.points_ego_m[0][0], e.element.points_ego_m[0][1]);
                first_seen = Some((e.score as f64, [x, y]));
            }
        }
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        assert!((mean - 2.0).abs() < 0.4, "mean {mean}");
        assert!(first_seen.is_some());
        // Consecutive frames share most false positives (same map position, same score).
        let mut q = NoisyPerception::new(lines(0), noise, 5);
        q.start_pass(0);
        // After 60 frames some are alive.
        for n in 0..60 {
            q.perceive_scored(&Pose2::new(-0.4 * (60 - n) as f64, 0.0, 0.0).unwrap());
        }
        let a = q.perceive_scored(&Pose2::new(0.0, 0.0, 0.0).unwrap());
        let b = q.perceive_scored(&Pose2::new(0.4, 0.0, 0.0).unwrap());
        let in_map = |s: &ScoredElement, pose: Pose2| {
            let (x, y) =
                pose.ego_to_map(s.element.points_ego_m[0][0], s.element.points_ego_m[0][1]);
            (s.score, (x * 1e6).round(), (y * 1e6).round())
        };
        let shared = a
            .iter()
            .filter(|s| {
                let m = in_map(s, Pose2::new(0.0, 0.0, 0.0).unwrap());
                b.iter()
                    .any(|t| in_map(t, Pose2::new(0.4, 0.0, 0.0).unwrap()) == m)
            })
            .count();
        assert!(
            !a.is_empty() && shared >= a.len().saturating_sub(1),
            "{shared} of {}",
            a.len()
        );
    }

    #[test]
    fn a_pass_carries_one_localization_bias() {
        let noise = NoiseOptions {
            correlated: true,
            loc_bias_m: 0.5,
            loc_bias_rad: 0.01,
            ..NoiseOptions::default()
        };
        noise.validate().unwrap();
        let mut loc = LocalizationError::new(noise);
        let mut rng = seeded(9);
        let pose = Pose2::new(10.0, 20.0, 0.3).unwrap();
        let mut biases = Vec::new();
        for _ in 0..4 {
            loc.start_pass(&mut rng);
            let b = loc.believed(&pose, &mut rng);
            for _ in 0..20 {
                assert_eq!(loc.believed(&pose, &mut rng), b);
            }
            biases.push((b.x_m - pose.x_m, b.y_m - pose.y_m));
        }
        assert!(biases.iter().any(|b| b.0.abs() > 0.05));
        assert!(biases.windows(2).all(|w| w[0] != w[1]));
        // A bias without the correlated model is refused.
        let bad = NoiseOptions {
            loc_bias_m: 0.5,
            ..NoiseOptions::default()
        };
        assert!(bad.validate().is_err());
    }
}
