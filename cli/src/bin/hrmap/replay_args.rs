//! `hrmap replay`: its arguments and the thin glue from them to `hrmap_cli::replay`.

use std::path::PathBuf;

use anyhow::bail;
use hrmap_cli::commands;
use hrmap_cli::replay::{self, NoiseOptions, ReplayOptions};

/// `hrmap replay`'s arguments.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// av2 (a sensor log folder, a folder of logs, a forecasting scenario folder or a
    /// folder of scenarios), nuscenes (a dataroot) or world (generated from --seed; --root
    /// is ignored).
    #[arg(long)]
    pub dataset: String,
    #[arg(long, default_value = ".")]
    pub root: PathBuf,
    /// The server's URL, or `local`: start hrmap-server (beside this executable) on
    /// loopback for this replay and stop it at the end.
    #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
    pub server: String,
    /// With --server local: the database URL to keep the map in (default: a temporary
    /// SQLite file, removed at the end).
    #[arg(long)]
    pub db: Option<String>,
    #[arg(long)]
    pub map: String,
    /// The policy of the map when the replay creates it (an existing map keeps its own).
    #[command(flatten)]
    pub policy: crate::args::PolicyArgs,
    /// oracle, noisy, model (the committed trained weights,
    /// model/hrmapnet-tiny-rendered.onnx, from the working directory) or model:FILE.onnx.
    #[arg(long, default_value = "oracle")]
    pub perception: String,
    /// model: the camera, render:PRESET (clean, urban, hard): each frame rendered at the
    /// vehicle's true pose (default: render:urban with --perception model, else black
    /// frames).
    #[arg(long)]
    pub camera: Option<String>,
    /// model with --camera: the rig (tiny, nuscenes, ring:N:HxW; default: the one matching
    /// the model).
    #[arg(long)]
    pub rig: Option<String>,
    /// nuscenes: the split (val, train, mini_val, mini_train; default: every scene).
    #[arg(long)]
    pub split: Option<String>,
    /// nuscenes: scene names, comma-separated (scene-0103,scene-0916).
    #[arg(long, value_delimiter = ',')]
    pub scenes: Option<Vec<String>>,
    /// nuscenes: only scenes of this location (boston-seaport, singapore-onenorth, ...).
    #[arg(long)]
    pub location: Option<String>,
    /// nuscenes: the table folder (default: the dataroot's one v1.0-* folder).
    #[arg(long)]
    pub version: Option<String>,
    /// noisy: standard deviation of each point, metres.
    #[arg(long, default_value_t = 0.1)]
    pub point_sigma: f64,
    /// noisy: probability of missing an element in a frame.
    #[arg(long, default_value_t = 0.1)]
    pub miss_rate: f64,
    /// noisy: mean false-positive elements per frame.
    #[arg(long, default_value_t = 0.5)]
    pub false_positives: f64,
    /// noisy and model: localization error sigma_t, metres.
    #[arg(long, default_value_t = 0.0)]
    pub sigma_t: f64,
    /// noisy and model: localization error sigma_r, radians.
    #[arg(long, default_value_t = 0.0)]
    pub sigma_r: f64,
    /// noisy and model: independent (errors drawn per frame) or correlated (misses last a
    /// pass, false positives --fp-frames frames, localization carries a bias and a walk).
    #[arg(long, default_value = "independent")]
    pub noise_model: String,
    /// correlated: standard deviation of each pass's localization bias, metres.
    #[arg(long, default_value_t = 0.0)]
    pub loc_bias_m: f64,
    /// correlated: standard deviation of each pass's yaw bias, radians.
    #[arg(long, default_value_t = 0.0)]
    pub loc_bias_rad: f64,
    /// correlated: standard deviation of the localization walk's step per frame, metres.
    #[arg(long, default_value_t = 0.0)]
    pub loc_walk_m: f64,
    /// correlated: frames a false positive lasts.
    #[arg(long, default_value_t = 30)]
    pub fp_frames: u32,
    /// noisy and model: seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// model: keep (instance, class) pairs scoring above this.
    #[arg(long, default_value_t = hrmap_client::onnx::DEFAULT_SCORE_THRESHOLD, allow_negative_numbers = true)]
    pub score_threshold: f32,
    /// model: cpu or cuda (falls back to CPU with the reason logged).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    #[arg(long, default_value_t = 1)]
    pub vehicles: usize,
    /// Times each vehicle drives its trajectory.
    #[arg(long, default_value_t = 1)]
    pub traversals: usize,
    /// Every vehicle drives every trajectory in turn (N vehicles: N passes over the same
    /// roads) instead of one trajectory each.
    #[arg(long)]
    pub tour: bool,
    /// Vehicle v starts v times this many milliseconds after the first.
    #[arg(long, default_value_t = 0)]
    pub start_interval_ms: u64,
    /// Score every n-th frame of each vehicle with Chamfer AP (0: none).
    #[arg(long, default_value_t = 5)]
    pub ap_every: usize,
    /// compact (fused uploads, DESIGN.md "Compact uploads"; the vehicles' default),
    /// every-frame (one upload per frame) or none (read-only: the vehicles use the map as it
    /// is, a pre-built map, and upload nothing).
    #[arg(long, default_value = "compact")]
    pub upload_strategy: String,
    /// compact: metres driven between uploads.
    #[arg(long, default_value_t = hrmap_client::upload::CompactConfig::default().every_m)]
    pub compact_every_m: f64,
    /// compact: also send the pixels whose operation agrees with the vehicle's cached tiles.
    #[arg(long)]
    pub compact_keep_agreeing: bool,
    /// compact: vote (one update per pixel with the value most frames of the stretch saw; the
    /// default) or exact (the frames' updates composed).
    #[arg(long)]
    pub compact_fusion: Option<String>,
    /// compact vote: leave out agreeing votes on pixels that N contrary votes could not flip
    /// (0: send every vote).
    #[arg(long, value_name = "N")]
    pub compact_settle: Option<u8>,
    /// Drive pass by pass (every vehicle one traversal of its route, then the next pass),
    /// measuring the map after each (report.json `passes`); instead of --traversals.
    #[arg(long)]
    pub passes: Option<usize>,
    /// Change the world after --change-after-pass passes (repeatable): shift:CLASS:METRES,
    /// remove:CLASS or add:ped_crossing (see docs/results.md "Stale maps").
    #[arg(long)]
    pub change: Vec<String>,
    /// The passes driven in the original world before --change applies.
    #[arg(long)]
    pub change_after_pass: Option<usize>,
    /// An adversarial vehicle alongside the fleet (with --passes):
    /// KIND[,repeat=K][,from-pass=P], KIND fabricate (a divider across the road that is not
    /// there) or erase (real dividers it does not report); see docs/results.md.
    #[arg(long, value_name = "SPEC")]
    pub adversary: Option<String>,
    /// No progress bar on stderr.
    #[arg(long)]
    pub quiet: bool,
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs a replay and writes its outputs.
pub async fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let ReplayArgs {
        dataset,
        root,
        server,
        db,
        map,
        policy,
        perception,
        camera,
        rig,
        split,
        scenes,
        location,
        version,
        point_sigma,
        miss_rate,
        false_positives,
        sigma_t,
        sigma_r,
        noise_model,
        loc_bias_m,
        loc_bias_rad,
        loc_walk_m,
        fp_frames,
        seed,
        score_threshold,
        device,
        vehicles,
        traversals,
        tour,
        start_interval_ms,
        ap_every,
        upload_strategy,
        compact_every_m,
        compact_keep_agreeing,
        compact_fusion,
        compact_settle,
        passes,
        change,
        change_after_pass,
        adversary,
        quiet,
        out,
    } = args;
    let correlated = match noise_model.as_str() {
        "independent" => false,
        "correlated" => true,
        other => bail!("--noise-model {other}: independent or correlated"),
    };
    let localization = NoiseOptions {
        sigma_t_m: sigma_t,
        sigma_r_rad: sigma_r,
        seed,
        correlated,
        loc_bias_m,
        loc_bias_rad,
        loc_walk_m,
        fp_frames,
        ..NoiseOptions::default()
    };
    if db.is_some() && server != "local" {
        bail!("--db goes with --server local (a server given by URL has its own database)");
    }
    let mut options = ReplayOptions::new(server.clone(), map);
    options.policy = policy.policy()?;
    options.vehicles = vehicles;
    options.traversals = traversals;
    options.ap_every = ap_every;
    options.tour = tour;
    options.start_interval = std::time::Duration::from_millis(start_interval_ms);
    options.passes = match passes {
        Some(passes) => {
            if traversals != 1 {
                bail!("--passes replaces --traversals; give one of them");
            }
            let plan = replay::PassPlan {
                passes,
                change_after: change_after_pass,
                changes: change
                    .iter()
                    .map(|c| c.parse())
                    .collect::<Result<Vec<replay::Change>, _>>()?,
                adversary: adversary.as_deref().map(str::parse).transpose()?,
            };
            plan.validate()?;
            Some(plan)
        }
        None if !change.is_empty() || change_after_pass.is_some() || adversary.is_some() => {
            bail!("--change, --change-after-pass and --adversary need --passes")
        }
        None => None,
    };
    let compact_flags =
        compact_keep_agreeing || compact_fusion.is_some() || compact_settle.is_some();
    if compact_flags && matches!(upload_strategy.as_str(), "every-frame" | "none") {
        bail!(
            "--compact-keep-agreeing, --compact-fusion and --compact-settle go with \
             --upload-strategy compact"
        );
    }
    options.strategy = match upload_strategy.as_str() {
        "every-frame" => hrmap_client::upload::UploadStrategy::EveryFrame,
        "none" => hrmap_client::upload::UploadStrategy::ReadOnly,
        "compact" => {
            let fusion = match (compact_fusion.as_deref().unwrap_or("vote"), compact_settle) {
                ("exact", None) => hrmap_client::upload::Fusion::Exact,
                ("exact", Some(_)) => bail!("--compact-settle goes with --compact-fusion vote"),
                ("vote", settle) => hrmap_client::upload::Fusion::Vote {
                    settle: settle.unwrap_or(hrmap_client::upload::DEFAULT_SETTLE),
                },
                (other, _) => bail!("--compact-fusion {other}: exact or vote"),
            };
            let c = hrmap_client::upload::CompactConfig {
                every_m: compact_every_m,
                skip_agreeing: !compact_keep_agreeing,
                fusion,
                ..hrmap_client::upload::CompactConfig::default()
            };
            c.validate()?;
            hrmap_client::upload::UploadStrategy::Compact(c)
        }
        other => bail!("--upload-strategy {other}: compact, every-frame or none"),
    };
    options.progress = !quiet;
    // `model` alone is the committed trained weights.
    let model_file = match perception.split_once(':') {
        None if perception == "model" => Some(commands::TRAINED_MODEL),
        Some(("model", file)) if !file.is_empty() => Some(file),
        _ => None,
    };
    match (perception.as_str(), model_file) {
        ("oracle", _) => options.noise = localization,
        ("noisy", _) => {
            options.noise = NoiseOptions {
                point_sigma_m: point_sigma,
                miss_rate,
                false_positives,
                ..localization
            }
        }
        (_, Some(file)) => {
            options.noise = localization;
            options.model = Some(PathBuf::from(file));
            options.onnx.score_threshold = score_threshold;
            options.onnx.execution = commands::execution(&device)?;
        }
        _ => bail!("--perception {perception}: oracle, noisy, model or model:FILE.onnx"),
    }
    // The trained weights see the urban camera unless told otherwise.
    let camera = camera.or_else(|| (perception == "model").then(|| "render:urban".to_string()));
    options.camera = match camera {
        Some(spec) => Some(replay::camera::CameraOptions::parse(&spec, rig, seed)?),
        None if rig.is_some() => bail!("--rig goes with --camera"),
        None => None,
    };
    options.check_camera()?;
    let source = match dataset.as_str() {
        "av2" => {
            if split.is_some() || scenes.is_some() || location.is_some() || version.is_some() {
                bail!("--split, --scenes, --location and --version select nuScenes scenes; --dataset av2 takes none");
            }
            replay::av2_source(&root)?
        }
        "nuscenes" => replay::nuscenes_source(
            &root,
            version.as_deref(),
            split.as_deref(),
            scenes.as_deref(),
            location.as_deref(),
        )?,
        "world" => hrmap_cli::datasets::world::world_source(seed)?,
        other => bail!("--dataset {other}: av2, nuscenes or world"),
    };
    // Started only once the options and the selection are known to be good.
    let local = if server == "local" {
        Some(commands::LocalServer::start(db.as_deref())?)
    } else {
        None
    };
    if let Some(l) = &local {
        options.server = l.url().to_owned();
    }
    let outcome = replay::replay(source, &options).await?;
    drop(local);
    outcome.write(&out)?;
    let r = &outcome.report;
    let ap = r
        .chamfer_ap
        .as_ref()
        .map_or(String::new(), |a| format!(", Chamfer mAP {:.4}", a.map));
    let rate = r
        .kb_per_km
        .map_or(String::new(), |k| format!(", {k:.1} KB/km"));
    println!(
        "replayed {} frames with {} vehicles on {} trajectories: mIoU {:.4}{ap}, {} uploads in {:.1} s \
         ({:.1} KB over {:.2} km{rate}); wrote {}",
        r.frames,
        r.vehicles,
        r.trajectories,
        r.miou,
        r.uploads,
        r.wall_s,
        r.upload_bytes as f64 / 1000.0,
        r.km_driven,
        out.join("report.json").display()
    );
    Ok(())
}
