//! Running a replay: the dataset's trajectory driven by N vehicles (tokio tasks, one client
//! each, start points staggered along the trajectory), then the server's map measured.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::{rasterize_region, MapElement, PolicyKind, Pose2, DEFAULT_HALF_WIDTH_M, RES_M};
use serde::Serialize;

use super::metrics::{covered, map_iou};
use super::noisy::{believed_pose, NoiseOptions, NoisyPerception, Rng};
use crate::connection::MapConnection;
use crate::datasets::av2_map::Av2Map;
use crate::datasets::av2_poses::{read_poses_feather, TimedPose};
use crate::drive::{DriveConfig, Vehicle};
use crate::error::{ClientError, Result};

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Server URL.
    pub server: String,
    /// Map name (created with the paper policy when missing).
    pub map: String,
    /// Vehicles driving at once.
    pub vehicles: usize,
    /// Times each vehicle drives the trajectory.
    pub traversals: usize,
    /// Frame period, ns (poses are subsampled to it; 100 ms = 10 Hz).
    pub frame_interval_ns: i64,
    /// Perception noise and localization error (all zero: the oracle).
    pub noise: NoiseOptions,
}

/// The replay's result (`report.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplayReport {
    /// Mean IoU over the three classes.
    pub miou: f64,
    /// IoU per class.
    pub iou: std::collections::BTreeMap<String, f64>,
    /// Precision per class (predicted map pixels that are GT).
    pub precision: std::collections::BTreeMap<String, f64>,
    /// Recall per class (GT pixels the map predicts).
    pub recall: std::collections::BTreeMap<String, f64>,
    /// Frames driven (all vehicles).
    pub frames: u64,
    /// Uploads the server acknowledged.
    pub uploads: u64,
    /// Vehicles.
    pub vehicles: usize,
    /// Pixels some window covered (the IoU's domain).
    pub covered_pixels: u64,
    /// Wall time of the drive, seconds.
    pub wall_s: f64,
    /// Uploads per second of wall time.
    pub uploads_per_s: f64,
}

fn subsample(poses: &[TimedPose], interval_ns: i64) -> Vec<TimedPose> {
    let mut out: Vec<TimedPose> = Vec::new();
    for p in poses {
        if out
            .last()
            .is_none_or(|l| p.timestamp_ns - l.timestamp_ns >= interval_ns)
        {
            out.push(*p);
        }
    }
    out
}

/// Replays one Argoverse 2 sensor log folder (`city_SE3_egovehicle.feather` and `map/`) with
/// oracle or noisy perception.
pub async fn replay_av2_log(root: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    if options.vehicles == 0 || options.traversals == 0 || options.frame_interval_ns <= 0 {
        return Err(ClientError::Config(
            "vehicles, traversals and the frame interval must be positive".into(),
        ));
    }
    options.noise.validate()?;
    let map = Av2Map::read(root)?;
    let poses = subsample(
        &read_poses_feather(&root.join("city_SE3_egovehicle.feather"))?,
        options.frame_interval_ns,
    );
    if poses.is_empty() {
        return Err(ClientError::BadFile {
            path: root.display().to_string(),
            reason: "no poses".into(),
        });
    }
    let elements = Arc::new(map.elements);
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
        Err(e) => return Err(e),
    };
    let run_id = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let start = Instant::now();
    let mut tasks = Vec::new();
    for v in 0..options.vehicles {
        let (elements, poses, options, policy) = (
            elements.clone(),
            poses.clone(),
            options.clone(),
            info.policy,
        );
        tasks.push(tokio::spawn(async move {
            let conn = MapConnection::connect(&options.server).await?;
            let mut config = DriveConfig::new(&options.map, format!("replay-v{v}"));
            config.upload_id_prefix = Some(format!("replay-{run_id}-v{v}"));
            config.refresh_timeout = Duration::from_secs(5);
            let seed = options.noise.seed.wrapping_add(v as u64 * 7919);
            let perception = NoisyPerception::new(elements, options.noise, seed);
            let mut vehicle = Vehicle::with_policy(conn, policy, perception, config)?;
            let mut rng = Rng::new(seed ^ 0x5eed);
            let offset = v * poses.len() / options.vehicles;
            let mut frames = 0u64;
            for t in 0..options.traversals {
                for n in 0..poses.len() {
                    let p = poses[(n + offset) % poses.len()];
                    let believed = believed_pose(&p.pose, &options.noise, &mut rng);
                    vehicle
                        .step(&p.pose, believed, p.timestamp_ns + t as i64)
                        .await?;
                    frames += 1;
                }
            }
            let stats = vehicle.shutdown(Duration::from_secs(60)).await;
            Ok::<_, ClientError>((frames, stats.applied + stats.duplicates))
        }));
    }
    let (mut frames, mut uploads) = (0, 0);
    for t in tasks {
        let (f, u) = t
            .await
            .map_err(|e| ClientError::Protocol(format!("a vehicle task failed: {e}")))??;
        frames += f;
        uploads += u;
    }
    let wall_s = start.elapsed().as_secs_f64();

    // The region the windows reached, the GT raster over it, the map the server holds.
    let pose_list: Vec<Pose2> = poses.iter().map(|p| p.pose).collect();
    let (mut lo_x, mut hi_x, mut lo_y, mut hi_y) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in &pose_list {
        lo_x = lo_x.min(p.x_m);
        hi_x = hi_x.max(p.x_m);
        lo_y = lo_y.min(p.y_m);
        hi_y = hi_y.max(p.y_m);
    }
    let i0 = ((lo_x - 35.0) / RES_M).floor() as i64;
    let j0 = ((lo_y - 35.0) / RES_M).floor() as i64;
    let width = (((hi_x + 35.0) / RES_M).ceil() as i64 - i0) as u32;
    let height = (((hi_y + 35.0) / RES_M).ceil() as i64 - j0) as u32;
    let gt_elements: Vec<MapElement> = elements
        .iter()
        .map(|e| MapElement::new(e.class, e.points.clone()))
        .collect();
    let gt = rasterize_region(&gt_elements, i0, j0, width, height, DEFAULT_HALF_WIDTH_M)?;
    let pred = crate::commands::region(&mut admin, &options.map, i0, j0, width, height).await?;
    let cover = covered(&pose_list, i0, j0, width, height);
    let m = map_iou(&pred, info.policy.params.s_th, &gt, &cover);
    Ok(ReplayReport {
        miou: m.miou,
        iou: m.named().map(|(n, v)| (n.to_owned(), v)).collect(),
        precision: hrmap_core::CHANNEL_NAMES
            .iter()
            .zip(m.precision)
            .map(|(n, v)| ((*n).to_owned(), v))
            .collect(),
        recall: hrmap_core::CHANNEL_NAMES
            .iter()
            .zip(m.recall)
            .map(|(n, v)| ((*n).to_owned(), v))
            .collect(),
        frames,
        uploads,
        vehicles: options.vehicles,
        covered_pixels: m.covered_pixels,
        wall_s,
        uploads_per_s: uploads as f64 / wall_s.max(1e-9),
    })
}
