//! One simulated vehicle of a replay: a real client (`Vehicle`) driving its route with its
//! perception, believed poses and per-frame Chamfer-AP records.

use std::sync::Arc;
use std::time::Duration;

use hrmap_core::{clip_to_window, EvalFrame, EvalGt, EvalPred, MapElement};

use super::camera::{CameraWorld, VehicleCamera};
use super::noisy::{seeded, LocalizationError, NoisyPerception};
use super::options::ReplayOptions;
use super::oracle::OraclePerception;
use super::perception::{ReplayPerception, Scored};
use crate::datasets::av2_poses::TimedPose as Pose2Timed;
use crate::error::Result;
use crate::progress::Progress;
use hrmap_client::onnx::OnnxPerception;
use hrmap_client::{DriveConfig, Vehicle};

pub(super) fn eval_points(e: &MapElement) -> Vec<[f64; 2]> {
    let mut p = e.points_ego_m.clone();
    if e.class.is_closed() {
        p.push(p[0]);
    }
    p
}

/// What one vehicle did.
pub(super) struct VehicleRun {
    pub(super) v: usize,
    pub(super) frames: u64,
    pub(super) uploads: u64,
    /// Request bytes of its acknowledged uploads.
    pub(super) upload_bytes: u64,
    /// Distance between its consecutive true poses along each leg, metres (the jumps from
    /// one leg to the next, and a leg's wrap to its start, are not driven).
    pub(super) driven_m: f64,
    pub(super) eval: Vec<EvalFrame>,
    /// The true pose of each scored frame (`eval`'s order).
    pub(super) eval_poses: Vec<hrmap_core::Pose2>,
    /// Time its drive loop took (retrieval, camera, inference, uploads).
    pub(super) loop_time: Duration,
    /// Of which rendering and inference.
    pub(super) render_time: Duration,
    /// Inference.
    pub(super) inference_time: Duration,
    /// Its perception, to drive on with (the next pass of a pass-by-pass replay).
    pub(super) perception: ReplayPerception,
}

/// The seed of vehicle `v`'s noise and localization error.
fn vehicle_seed(options: &ReplayOptions, v: usize) -> u64 {
    options.noise.seed.wrapping_add(v as u64 * 7919)
}

/// Vehicle `v`'s perception: its own model session, or noisy GT with its own seed.
pub(super) fn perception_for(
    v: usize,
    options: &ReplayOptions,
    oracle: &OraclePerception,
    world: &CameraWorld,
) -> Result<ReplayPerception> {
    Ok(match &options.model {
        Some(path) => {
            let mut onnx = options.onnx;
            if options.vehicles > 1 && onnx.intra_threads.is_none() {
                onnx.intra_threads = Some(1);
            }
            let model = OnnxPerception::load(path, onnx)?;
            let spec = model.spec();
            let frame =
                hrmap_client::onnx::CameraFrame::zeros(spec.num_cams, spec.image_h, spec.image_w);
            let camera = match &options.camera {
                Some(c) => {
                    let rig = c.rig_for(spec.num_cams, spec.image_h, spec.image_w)?;
                    Some(Box::new(VehicleCamera::new(
                        oracle.elements(),
                        world.clone(),
                        c,
                        rig,
                        vehicle_seed(options, v),
                    )?))
                }
                None => None,
            };
            ReplayPerception::Model {
                model: Box::new(model),
                frame,
                camera,
                inference: Duration::ZERO,
            }
        }
        None => ReplayPerception::Noisy(Box::new(NoisyPerception::new(
            oracle.clone(),
            options.noise,
            vehicle_seed(options, v),
        ))),
    })
}

/// Capture time between a vehicle's traversals (traversal `t` is stamped `t` days after the
/// log's own times): a later pass is another day, as a fleet's would be, and another hour
/// for the `fresh` rule's one vote per vehicle and hour.
pub const PASS_INTERVAL_NS: i64 = 86_400_000_000_000;

/// Legs driven in order each traversal: a trajectory and the pose to start it at.
pub(super) type Route = Vec<(Arc<Vec<Pose2Timed>>, usize)>;

/// One vehicle's assignment.
pub(super) struct VehicleJob {
    pub(super) v: usize,
    pub(super) perception: ReplayPerception,
    /// The GT the frames are scored against.
    pub(super) oracle: OraclePerception,
    pub(super) route: Route,
    /// The traversals of the route to drive (their numbers offset the timestamps).
    pub(super) traversals: std::ops::Range<usize>,
    pub(super) options: ReplayOptions,
    pub(super) policy: hrmap_core::Policy,
    pub(super) run_id: u128,
    pub(super) progress: Arc<Progress>,
    /// Times each traversal is driven and uploaded, with the same capture times (1 for an
    /// honest vehicle; an adversary's `repeat`).
    pub(super) repeat: usize,
}

/// Drives one vehicle.
pub(super) async fn drive_vehicle(job: VehicleJob) -> Result<VehicleRun> {
    let VehicleJob {
        v,
        perception,
        route,
        traversals,
        oracle,
        options,
        policy,
        run_id,
        progress,
        repeat,
    } = job;
    tokio::time::sleep(options.start_interval * v as u32).await;
    let conn = crate::connect(&options.server).await?;
    let mut config = DriveConfig::new(&options.map, format!("replay-v{v}"));
    config.upload_id_prefix = Some(format!("replay-{run_id}-v{v}-t{}", traversals.start));
    config.refresh_timeout = Duration::from_secs(5);
    config.strategy = options.strategy;
    let mut vehicle = Vehicle::with_policy(conn, policy, Scored::new(perception), config)?;
    let mut rng = seeded(vehicle_seed(&options, v) ^ 0x5eed ^ traversals.start as u64);
    let (mut frames, mut driven_m, mut eval) = (0u64, 0.0, Vec::new());
    let mut eval_poses = Vec::new();
    let mut localization = LocalizationError::new(options.noise);
    let (render_before, inference_before) = vehicle.perception_mut().times();
    let loop_start = std::time::Instant::now();
    let repeated = traversals.flat_map(|t| std::iter::repeat_n(t, repeat.max(1)));
    for t in repeated {
        localization.start_pass(&mut rng);
        vehicle.perception_mut().start_pass(t as u64);
        // Each pose with whether it follows the previous one along the road.
        let poses = route.iter().flat_map(|(leg, start)| {
            (0..leg.len()).map(move |n| {
                let i = (n + start) % leg.len();
                (leg[i], n > 0 && i > 0)
            })
        });
        let mut last: Option<hrmap_core::Pose2> = None;
        for (p, follows) in poses {
            if let (true, Some(prev)) = (follows, last) {
                driven_m += (p.pose.x_m - prev.x_m).hypot(p.pose.y_m - prev.y_m);
            }
            last = Some(p.pose);
            let believed = localization.believed(&p.pose, &mut rng);
            vehicle
                .step(
                    &p.pose,
                    believed,
                    p.timestamp_ns + t as i64 * PASS_INTERVAL_NS,
                )
                .await?;
            if options.ap_every > 0 && frames.is_multiple_of(options.ap_every as u64) {
                let gt = clip_to_window(&oracle.elements_at(&p.pose));
                let mut pred = Vec::new();
                for s in vehicle.perception_mut().last() {
                    for e in clip_to_window(std::slice::from_ref(&s.element)) {
                        pred.push(EvalPred {
                            class_id: e.class.channel(),
                            score: f64::from(s.score),
                            points: eval_points(&e),
                        });
                    }
                }
                eval_poses.push(p.pose);
                eval.push(EvalFrame {
                    gt: gt
                        .iter()
                        .map(|e| EvalGt {
                            class_id: e.class.channel(),
                            points: eval_points(e),
                        })
                        .collect(),
                    pred,
                });
            }
            frames += 1;
            progress.inc();
        }
    }
    let loop_time = loop_start.elapsed();
    let (render_after, inference_after) = vehicle.perception_mut().times();
    let (stats, perception) = vehicle.finish(Duration::from_secs(60)).await;
    Ok(VehicleRun {
        v,
        frames,
        uploads: stats.applied + stats.duplicates,
        upload_bytes: stats.bytes_acknowledged,
        driven_m,
        eval,
        eval_poses,
        loop_time,
        render_time: render_after - render_before,
        inference_time: inference_after - inference_before,
        perception: perception.into_inner(),
    })
}
