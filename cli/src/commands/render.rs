//! `hrmap render`: a camera data set from any source the replays read (docs/DESIGN.md
//! "Rendered data sets"): poses every `every_m` metres along each trajectory, each rendered
//! through a rig under a preset, with the ground truth in the ego frame.
//!
//! `DIR/images.npy` uint8 `[N, N_cam, 3, H, W]`, `DIR/ego2img.npy` float32
//! `[N, N_cam, 4, 4]`, `DIR/poses.csv` (`timestamp_ns,x_m,y_m,yaw_rad`), `DIR/gt.json`,
//! `DIR/meta.json`, `DIR/preview.png` (a few frames with the ground truth drawn on them).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use hrmap_core::{clip_to_window, MapElement, Pose2};
use hrmap_render::{Frame, Look, Renderer, Rig};
use serde::Serialize;

use crate::datasets::av2_poses::TimedPose;
use crate::error::{CliError, Result};
use crate::formats::npy::{self, Dtype};
use crate::progress::Progress;
use crate::replay::camera::{scene_of, CameraWorld};
use crate::replay::{OraclePerception, ReplaySource};

/// What to render.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// The rig's name.
    pub rig: String,
    /// The preset's name.
    pub preset: String,
    /// The seed of the world's look and of every frame's conditions.
    pub seed: u64,
    /// Metres driven between two frames.
    pub every_m: f64,
    /// Most frames (None: all).
    pub max_frames: Option<usize>,
    /// Where to write (created; must not hold a data set already).
    pub out: PathBuf,
    /// Show a progress bar.
    pub progress: bool,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct RenderSummary {
    /// Frames.
    pub frames: usize,
    /// `(N_cam, H, W)`.
    pub shape: (usize, usize, usize),
    /// Frames per second of the rendering alone.
    pub render_fps: f64,
}

#[derive(Serialize)]
struct GtElement {
    class: &'static str,
    points_ego_m: Vec<[f64; 2]>,
}

#[derive(Serialize)]
struct GtFrame {
    index: usize,
    /// Index into `meta.json`'s `trajectories`: the drive the frame belongs to.
    trajectory: usize,
    timestamp_ns: i64,
    elements: Vec<GtElement>,
}

#[derive(Serialize)]
struct Meta<'a> {
    format: &'static str,
    source: &'a str,
    trajectories: Vec<&'a str>,
    rig: &'a str,
    cameras: Vec<&'a str>,
    preset: &'a str,
    seed: u64,
    every_m: f64,
    frames: usize,
    image_shape: [usize; 3],
    window_coverage: f64,
    tool: String,
}

/// The poses `every_m` metres apart along each trajectory (the first pose of each included).
pub fn poses_every(source: &ReplaySource, every_m: f64) -> Vec<(usize, TimedPose)> {
    let mut out = Vec::new();
    for (t, traj) in source.trajectories.iter().enumerate() {
        let mut last: Option<Pose2> = None;
        let mut since = 0.0;
        for p in &traj.poses {
            let first = last.is_none();
            if let Some(l) = last {
                since += (p.pose.x_m - l.x_m).hypot(p.pose.y_m - l.y_m);
            }
            last = Some(p.pose);
            if first || since >= every_m {
                out.push((t, *p));
                since = 0.0;
            }
        }
    }
    out
}

/// Checks the options (before anything is written).
pub fn check(options: &RenderOptions) -> Result<(Rig, Look)> {
    if !(options.every_m.is_finite() && options.every_m > 0.0) {
        return Err(CliError::Config(format!(
            "--every-m {} must be a positive distance in metres",
            options.every_m
        )));
    }
    if options.max_frames == Some(0) {
        return Err(CliError::Config("--max-frames must be at least 1".into()));
    }
    let rig = Rig::by_name(&options.rig)?;
    let look = Look::preset(&options.preset)?;
    if options.out.join("meta.json").exists() {
        return Err(CliError::Config(format!(
            "{} already holds a data set (meta.json); choose another --out",
            options.out.display()
        )));
    }
    Ok((rig, look))
}

/// Renders a data set of `source` into `options.out`.
pub fn render_dataset(source: &ReplaySource, options: &RenderOptions) -> Result<RenderSummary> {
    let (rig, look) = check(options)?;
    let world = CameraWorld {
        drivable: source.drivable.clone(),
        paint: source.paint.clone(),
    };
    let scene = scene_of(&source.elements, &world, &look, options.seed)?;
    let mut chosen = poses_every(source, options.every_m);
    if let Some(n) = options.max_frames {
        chosen.truncate(n);
    }
    if chosen.is_empty() {
        return Err(CliError::Config("the source has no pose to render".into()));
    }
    let renderer = Renderer {
        scene,
        rig,
        look,
        seed: options.seed,
        threads: 1,
    };
    let oracle = OraclePerception::new(source.elements.clone());
    let (n_cam, h, w) = renderer.rig.shape();
    let progress = Progress::new("render", "frames", chosen.len() as u64, options.progress);
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(|source| CliError::Io {
        path: out.display().to_string(),
        source,
    })?;
    let n = chosen.len();
    // The images go to disk frame by frame (a data set of thousands of frames does not fit
    // in memory); meta.json, written last, marks the set complete.
    let mut images = npy::U8Writer::create(&out.join("images.npy"), &[n, n_cam, 3, h, w])?;
    let mut ego2img: Vec<f32> = Vec::with_capacity(chosen.len() * n_cam * 16);
    let mut gt = Vec::with_capacity(chosen.len());
    let mut previews: Vec<(Frame, Vec<MapElement>)> = Vec::new();
    let preview_every = chosen.len().div_ceil(4).max(1);
    let start = std::time::Instant::now();
    for (i, (trajectory, p)) in chosen.iter().enumerate() {
        let frame = renderer.frame(&p.pose, i as u64);
        images.push(&frame.images_u8())?;
        ego2img.extend_from_slice(&frame.ego2img);
        let elements = clip_to_window(&oracle.elements_at(&p.pose));
        if i % preview_every == 0 && previews.len() < 4 {
            previews.push((frame, elements.clone()));
        }
        gt.push(GtFrame {
            index: i,
            trajectory: *trajectory,
            timestamp_ns: p.timestamp_ns,
            elements: elements
                .into_iter()
                .map(|e| GtElement {
                    class: e.class.name(),
                    points_ego_m: e.points_ego_m,
                })
                .collect(),
        });
        progress.inc();
    }
    let render_s = start.elapsed().as_secs_f64();
    progress.finish();
    images.finish()?;
    let e2i: Vec<u8> = ego2img.iter().flat_map(|v| v.to_le_bytes()).collect();
    npy::write(
        &out.join("ego2img.npy"),
        &[n, n_cam, 4, 4],
        Dtype::F32,
        &e2i,
    )?;
    let mut csv = String::from("timestamp_ns,x_m,y_m,yaw_rad\n");
    for (_, p) in &chosen {
        csv.push_str(&format!(
            "{},{},{},{}\n",
            p.timestamp_ns, p.pose.x_m, p.pose.y_m, p.pose.yaw_rad
        ));
    }
    write_text(&out.join("poses.csv"), &csv)?;
    write_text(
        &out.join("gt.json"),
        &serde_json::to_string(&serde_json::json!({ "frames": gt }))?,
    )?;
    let meta = Meta {
        format: "hrmap-render-v1",
        source: &source.description,
        trajectories: source
            .trajectories
            .iter()
            .map(|t| t.name.as_str())
            .collect(),
        rig: &renderer.rig.name,
        cameras: renderer
            .rig
            .cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect(),
        preset: &renderer.look.name,
        seed: options.seed,
        every_m: options.every_m,
        frames: n,
        image_shape: [3, h, w],
        window_coverage: renderer.rig.window_coverage(),
        tool: format!("hrmap {}", env!("CARGO_PKG_VERSION")),
    };
    write_text(
        &out.join("meta.json"),
        &serde_json::to_string_pretty(&meta)?,
    )?;
    super::render_preview::write_preview(&out.join("preview.png"), &renderer.rig, &previews)?;
    Ok(RenderSummary {
        frames: n,
        shape: (n_cam, h, w),
        render_fps: n as f64 / render_s.max(1e-9),
    })
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    let io = |source| CliError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::File::create(path).map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)
}
