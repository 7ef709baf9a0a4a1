//! Running a replay: N vehicles (tokio tasks, one real client each) drive the source's
//! trajectories against a server, the map is measured while they drive (checkpoints) and at
//! the end, and per-frame predictions are scored with Chamfer AP.
//!
//! Vehicle `v` drives trajectory `v mod T` (T trajectories); the vehicles that share a
//! trajectory start staggered evenly along it and wrap around, `traversals` times. On a tour
//! (`ReplayOptions::tour`) every vehicle drives all T trajectories one after another, starting
//! with trajectory `v mod T`: N vehicles then make N passes over the same roads.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::{
    chamfer_ap, clip_to_window, EvalFrame, EvalGt, EvalPred, MapElement, PolicyKind, Pose2,
    CHANNEL_NAMES,
};
use serde::Serialize;

use super::metrics::MapIou;
use super::noisy::{believed_pose, seeded, NoiseOptions, NoisyPerception};
use super::oracle::OraclePerception;
use super::perception::{ReplayPerception, Scored};
use super::plot::{write_iou_chart, write_map_vs_gt, Checkpoint, MapPicture};
use super::progress::Progress;
use super::regions::{measure, regions, Region};
use super::source::ReplaySource;
use crate::datasets::av2_poses::TimedPose as Pose2Timed;
use crate::error::{CliError, Result};
use hrmap_client::onnx::{OnnxOptions, OnnxPerception};
use hrmap_client::ClientError;
use hrmap_client::MapConnection;
use hrmap_client::{DriveConfig, Vehicle};

/// The Chamfer thresholds of the replay's AP, metres.
pub const AP_THRESHOLDS_M: [f64; 3] = [0.5, 1.0, 1.5];

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Server URL.
    pub server: String,
    /// Map name (created with the paper policy when missing).
    pub map: String,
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
}

impl ReplayOptions {
    /// Defaults: 1 vehicle, 1 traversal, 10 Hz, the oracle, AP on every 5th frame, 20
    /// checkpoints, no progress bar.
    pub fn new(server: impl Into<String>, map: impl Into<String>) -> Self {
        Self {
            server: server.into(),
            map: map.into(),
            vehicles: 1,
            traversals: 1,
            frame_interval_ns: 100_000_000,
            noise: NoiseOptions::default(),
            model: None,
            onnx: OnnxOptions::default(),
            ap_every: 5,
            checkpoints: 20,
            progress: false,
            tour: false,
            start_interval: Duration::ZERO,
        }
    }
}

/// Chamfer AP of the scored frames.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplayAp {
    /// `ap[class]["0.5" | "1.0" | "1.5"]`.
    pub ap: BTreeMap<String, BTreeMap<String, f64>>,
    /// Mean over classes and thresholds.
    #[serde(rename = "mAP")]
    pub map: f64,
    /// Frames scored.
    pub frames: usize,
}

/// The replay's result (`report.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplayReport {
    /// What was replayed.
    pub source: String,
    /// `oracle`, `noisy` or `model:FILE`.
    pub perception: String,
    /// Mean IoU over the three classes.
    pub miou: f64,
    /// IoU per class.
    pub iou: BTreeMap<String, f64>,
    /// Precision per class (predicted map pixels that are GT).
    pub precision: BTreeMap<String, f64>,
    /// Recall per class (GT pixels the map predicts).
    pub recall: BTreeMap<String, f64>,
    /// Frames driven (all vehicles).
    pub frames: u64,
    /// Uploads the server acknowledged.
    pub uploads: u64,
    /// Vehicles.
    pub vehicles: usize,
    /// Trajectories they drove.
    pub trajectories: usize,
    /// Pixels some window covered (the IoU's domain).
    pub covered_pixels: u64,
    /// Wall time of the drive, seconds.
    pub wall_s: f64,
    /// Uploads per second of wall time.
    pub uploads_per_s: f64,
    /// Chamfer AP of the per-frame predictions against the per-frame GT.
    pub chamfer_ap: Option<ReplayAp>,
    /// The map measured while the fleet drove, the final state last.
    pub timeline: Vec<Checkpoint>,
}

/// A report and what the pictures need.
pub struct ReplayOutcome {
    /// The report.
    pub report: ReplayReport,
    /// The largest region's final map values, GT and coverage.
    pub picture: Option<(Region, Vec<u8>)>,
    /// The map's threshold.
    pub s_th: u8,
}

impl ReplayOutcome {
    /// Writes `report.json`, `iou.png` (IoU over uploads) and `map.png` (map beside GT) into
    /// `dir` (created).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| CliError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let report = dir.join("report.json");
        let text = serde_json::to_string_pretty(&self.report)?;
        std::fs::write(&report, text + "\n").map_err(io(&report))?;
        write_iou_chart(&dir.join("iou.png"), &self.report.timeline)?;
        if let Some((region, values)) = &self.picture {
            let picture = MapPicture {
                values,
                s_th: self.s_th,
                gt: &region.gt,
                covered: &region.covered,
                width: region.width as usize,
                height: region.height as usize,
                origin_px: (region.i0, region.j0),
            };
            write_map_vs_gt(&dir.join("map.png"), &picture)?;
        }
        Ok(())
    }
}

fn checkpoint(m: &MapIou, uploads: u64, elapsed_s: f64) -> Checkpoint {
    Checkpoint {
        uploads,
        elapsed_s,
        miou: m.miou,
        iou: m.iou,
    }
}

fn eval_points(e: &MapElement) -> Vec<[f64; 2]> {
    let mut p = e.points_ego_m.clone();
    if e.class.is_closed() {
        p.push(p[0]);
    }
    p
}

/// What one vehicle did.
struct VehicleRun {
    frames: u64,
    uploads: u64,
    eval: Vec<EvalFrame>,
}

/// The seed of vehicle `v`'s noise and localization error.
fn vehicle_seed(options: &ReplayOptions, v: usize) -> u64 {
    options.noise.seed.wrapping_add(v as u64 * 7919)
}

/// Vehicle `v`'s perception: its own model session, or noisy GT with its own seed.
fn perception_for(
    v: usize,
    options: &ReplayOptions,
    oracle: &OraclePerception,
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
            ReplayPerception::Model {
                model: Box::new(model),
                frame,
            }
        }
        None => ReplayPerception::Noisy(Box::new(NoisyPerception::new(
            oracle.clone(),
            options.noise,
            vehicle_seed(options, v),
        ))),
    })
}

/// One vehicle's assignment.
struct VehicleJob {
    v: usize,
    perception: ReplayPerception,
    /// The GT the frames are scored against.
    oracle: OraclePerception,
    /// Legs driven in order each traversal: a trajectory and the pose to start it at.
    route: Vec<(Arc<Vec<Pose2Timed>>, usize)>,
    options: ReplayOptions,
    policy: hrmap_core::Policy,
    run_id: u128,
    progress: Arc<Progress>,
}

/// Drives one vehicle.
async fn drive_vehicle(job: VehicleJob) -> Result<VehicleRun> {
    let VehicleJob {
        v,
        perception,
        route,
        oracle,
        options,
        policy,
        run_id,
        progress,
    } = job;
    tokio::time::sleep(options.start_interval * v as u32).await;
    let conn = MapConnection::connect(&options.server).await?;
    let mut config = DriveConfig::new(&options.map, format!("replay-v{v}"));
    config.upload_id_prefix = Some(format!("replay-{run_id}-v{v}"));
    config.refresh_timeout = Duration::from_secs(5);
    let mut vehicle = Vehicle::with_policy(conn, policy, Scored::new(perception), config)?;
    let mut rng = seeded(vehicle_seed(&options, v) ^ 0x5eed);
    let mut out = VehicleRun {
        frames: 0,
        uploads: 0,
        eval: Vec::new(),
    };
    for t in 0..options.traversals {
        let poses = route
            .iter()
            .flat_map(|(leg, start)| (0..leg.len()).map(move |n| leg[(n + start) % leg.len()]));
        for p in poses {
            let believed = believed_pose(&p.pose, &options.noise, &mut rng);
            vehicle
                .step(&p.pose, believed, p.timestamp_ns + t as i64)
                .await?;
            if options.ap_every > 0 && out.frames.is_multiple_of(options.ap_every as u64) {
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
                out.eval.push(EvalFrame {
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
            out.frames += 1;
            progress.inc();
        }
    }
    let stats = vehicle.shutdown(Duration::from_secs(60)).await;
    out.uploads = stats.applied + stats.duplicates;
    Ok(out)
}

/// Replays `source` (see the module docs).
pub async fn replay(source: ReplaySource, options: &ReplayOptions) -> Result<ReplayOutcome> {
    if options.vehicles == 0 || options.traversals == 0 || options.frame_interval_ns <= 0 {
        return Err(CliError::Config(
            "vehicles, traversals and the frame interval must be positive".into(),
        ));
    }
    options.noise.validate()?;
    // Every vehicle's perception first: a missing runtime or a broken model fails here,
    // before the map is created or anything uploaded.
    let oracle = OraclePerception::new(source.elements.clone());
    let perceptions = (0..options.vehicles)
        .map(|v| perception_for(v, options, &oracle))
        .collect::<Result<Vec<_>>>()?;
    let trajectories: Vec<Arc<Vec<Pose2Timed>>> = source
        .trajectories
        .iter()
        .map(|t| Arc::new(t.subsampled(options.frame_interval_ns).poses))
        .filter(|p| !p.is_empty())
        .collect();
    if trajectories.is_empty() {
        return Err(CliError::Config("no trajectory has a pose".into()));
    }
    let n_traj = trajectories.len();
    let routes: Vec<Vec<(Arc<Vec<Pose2Timed>>, usize)>> = (0..options.vehicles)
        .map(|v| {
            let t = v % n_traj;
            let sharing = (options.vehicles - t).div_ceil(n_traj);
            let legs = if options.tour { n_traj } else { 1 };
            (0..legs)
                .map(|k| {
                    let leg = &trajectories[(t + k) % n_traj];
                    (leg.clone(), (v / n_traj) * leg.len() / sharing)
                })
                .collect()
        })
        .collect();
    // Only the trajectories some vehicle drives count for the coverage.
    let driven = if options.tour {
        n_traj
    } else {
        options.vehicles.min(n_traj)
    };
    let all_poses: Vec<Vec<Pose2>> = trajectories
        .iter()
        .take(driven)
        .map(|t| t.iter().map(|p| p.pose).collect())
        .collect();
    let regions = Arc::new(regions(&all_poses, &source.elements)?);

    let mut admin = MapConnection::connect(&options.server).await?;
    let info = match admin.get_map(&options.map).await {
        Ok(info) => info,
        Err(ClientError::Status {
            code: tonic::Code::NotFound,
            ..
        }) => {
            admin
                .create_map_default(&options.map, PolicyKind::Paper)
                .await?
        }
        Err(e) => return Err(e.into()),
    };
    let s_th = info.policy.params.s_th;
    let uploads_before = info.uploads;
    let run_id = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let total_frames: u64 = routes
        .iter()
        .flatten()
        .map(|(t, _)| (t.len() * options.traversals) as u64)
        .sum();
    let progress = Arc::new(Progress::new(total_frames, options.progress));

    // Checkpoints: measured by a monitor while the fleet drives.
    let done = Arc::new(AtomicBool::new(false));
    let start = Instant::now();
    let monitor = {
        let (done, server, map) = (done.clone(), options.server.clone(), options.map.clone());
        let shared = regions.clone();
        let step = (total_frames / options.checkpoints.max(1) as u64).max(1);
        let wanted = options.checkpoints;
        tokio::spawn(async move {
            let mut conn = MapConnection::connect(&server).await?;
            let mut points = Vec::new();
            let mut next = step;
            while !done.load(Ordering::SeqCst) && points.len() < wanted {
                let uploads = conn
                    .get_map(&map)
                    .await?
                    .uploads
                    .saturating_sub(uploads_before);
                if uploads >= next {
                    let (m, _) = measure(&mut conn, &map, &shared, s_th, false).await?;
                    points.push(checkpoint(&m, uploads, start.elapsed().as_secs_f64()));
                    next = uploads + step;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Ok::<_, CliError>(points)
        })
    };

    let mut tasks = Vec::new();
    for (v, (route, perception)) in routes.into_iter().zip(perceptions).enumerate() {
        tasks.push(tokio::spawn(drive_vehicle(VehicleJob {
            v,
            perception,
            route,
            oracle: oracle.clone(),
            options: options.clone(),
            policy: info.policy,
            run_id,
            progress: progress.clone(),
        })));
    }
    let (mut frames, mut uploads, mut eval) = (0, 0, Vec::new());
    let mut failure = None;
    for t in tasks {
        match t.await {
            Ok(Ok(r)) => {
                frames += r.frames;
                uploads += r.uploads;
                eval.extend(r.eval);
            }
            Ok(Err(e)) => failure = failure.or(Some(e)),
            Err(e) => {
                failure = failure.or(Some(CliError::Task {
                    task: "a simulated vehicle",
                    source: e,
                }))
            }
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    done.store(true, Ordering::SeqCst);
    progress.finish();
    let mut timeline = monitor.await.map_err(|source| CliError::Task {
        task: "the map monitor",
        source,
    })??;
    if let Some(e) = failure {
        return Err(e);
    }

    let (m, values) = measure(&mut admin, &options.map, &regions, s_th, true).await?;
    timeline.push(checkpoint(&m, uploads, wall_s));
    let chamfer_ap = if eval.is_empty() {
        None
    } else {
        let r = chamfer_ap(&eval, CHANNEL_NAMES.len(), &AP_THRESHOLDS_M)?;
        Some(ReplayAp {
            ap: CHANNEL_NAMES
                .iter()
                .zip(&r.ap)
                .map(|(name, row)| {
                    (
                        (*name).to_owned(),
                        AP_THRESHOLDS_M
                            .iter()
                            .zip(row)
                            .map(|(t, ap)| (format!("{t:.1}"), *ap))
                            .collect(),
                    )
                })
                .collect(),
            map: r.mean_ap,
            frames: eval.len(),
        })
    };
    let named = |a: [f64; 3]| -> BTreeMap<String, f64> {
        CHANNEL_NAMES
            .iter()
            .zip(a)
            .map(|(n, v)| ((*n).to_owned(), v))
            .collect()
    };
    let perception = match &options.model {
        Some(p) => format!("model:{}", p.display()),
        None if options.noise.is_oracle() => "oracle".to_owned(),
        None => "noisy".to_owned(),
    };
    let report = ReplayReport {
        source: source.description.clone(),
        perception,
        miou: m.miou,
        iou: named(m.iou),
        precision: named(m.precision),
        recall: named(m.recall),
        frames,
        uploads,
        vehicles: options.vehicles,
        trajectories: n_traj,
        covered_pixels: m.covered_pixels,
        wall_s,
        uploads_per_s: uploads as f64 / wall_s.max(1e-9),
        chamfer_ap,
        timeline,
    };
    // The picture: the largest region.
    let largest = (0..regions.len()).max_by_key(|&i| regions[i].covered_count());
    let picture = largest.and_then(|i| Some((regions[i].clone(), values.into_iter().nth(i)?)));
    Ok(ReplayOutcome {
        report,
        picture,
        s_th,
    })
}
