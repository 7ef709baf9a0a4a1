//! Running a replay: N vehicles (tokio tasks, one real client each) drive the source's
//! trajectories against a server, the map is measured while they drive (checkpoints) and at
//! the end, and per-frame predictions are scored with Chamfer AP.
//!
//! Vehicle `v` drives trajectory `v mod T` (T trajectories); the vehicles that share a
//! trajectory start staggered evenly along it and wrap around, `traversals` times. On a tour
//! (`ReplayOptions::tour`) every vehicle drives all T trajectories one after another, starting
//! with trajectory `v mod T`: N vehicles then make N passes over the same roads.
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::{chamfer_ap, PolicyKind, Pose2, CHANNEL_NAMES};

use super::oracle::OraclePerception;
use super::regions::{measure, regions};
use super::source::ReplaySource;
use crate::datasets::av2_poses::TimedPose as Pose2Timed;
use crate::error::{CliError, Result};
use crate::progress::Progress;
use hrmap_client::ClientError;

use super::options::{ReplayOptions, AP_THRESHOLDS_M};
use super::report::{checkpoint, ReplayAp, ReplayOutcome, ReplayReport, VehicleBytes};
use super::vehicle::{drive_vehicle, perception_for, VehicleJob};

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

    let mut admin = crate::connect(&options.server).await?;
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
    let progress = Arc::new(Progress::new(
        "replay",
        "frames",
        total_frames,
        options.progress,
    ));

    // Checkpoints: measured by a monitor while the fleet drives.
    let done = Arc::new(AtomicBool::new(false));
    let start = Instant::now();
    let monitor = {
        let (done, server, map) = (done.clone(), options.server.clone(), options.map.clone());
        let shared = regions.clone();
        let step = (total_frames / options.checkpoints.max(1) as u64).max(1);
        let wanted = options.checkpoints;
        tokio::spawn(async move {
            let mut conn = crate::connect(&server).await?;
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
    let mut per_vehicle = Vec::new();
    let mut failure = None;
    for t in tasks {
        match t.await {
            Ok(Ok(r)) => {
                frames += r.frames;
                uploads += r.uploads;
                per_vehicle.push(VehicleBytes {
                    vehicle: r.v,
                    upload_bytes: r.upload_bytes,
                    km_driven: r.driven_m / 1000.0,
                    kb_per_km: VehicleBytes::kb_per_km(r.upload_bytes, r.driven_m / 1000.0),
                });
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
    per_vehicle.sort_by_key(|b| b.vehicle);
    let upload_bytes: u64 = per_vehicle.iter().map(|b| b.upload_bytes).sum();
    let km_driven: f64 = per_vehicle.iter().map(|b| b.km_driven).sum();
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
        upload_strategy: match options.strategy {
            hrmap_client::UploadStrategy::EveryFrame => "every-frame",
            hrmap_client::UploadStrategy::Compact(_) => "compact",
        }
        .to_owned(),
        upload_bytes,
        km_driven,
        kb_per_km: VehicleBytes::kb_per_km(upload_bytes, km_driven),
        per_vehicle,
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
