//! `hrmap`: the HRMap command line (maps, uploads, local priors, regions).

use std::path::PathBuf;

use anyhow::{bail, Context};

mod replay_args;
use clap::{Parser, Subcommand, ValueEnum};
use hrmap_cli::commands::{self, UploadOptions};
use hrmap_cli::formats::npy::{self, Dtype};
use hrmap_cli::formats::read_poses;
use hrmap_client::{MapConnection, RetryPolicy};
use hrmap_core::{
    Policy, PolicyKind, CHANNELS, LOCAL_COLS, LOCAL_ROWS, QUERY_CELLS, QUERY_COLS, QUERY_ROWS,
};

#[derive(Parser)]
#[command(
    name = "hrmap",
    version,
    about = "HRMap client: maps, uploads, priors, rasterizing, regions"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum PolicyArg {
    Paper,
    Hrmapnet,
}

#[derive(Subcommand)]
enum MapCommand {
    /// Create a map with a merge policy (parameters default to DESIGN.md's).
    Create {
        #[arg(long)]
        server: String,
        #[arg(long)]
        name: String,
        #[arg(long, value_enum, default_value = "paper")]
        policy: PolicyArg,
        /// Override S+.
        #[arg(long)]
        s_plus: Option<u8>,
        /// Override S-.
        #[arg(long)]
        s_minus: Option<u8>,
        /// Override S_th (a prior when v > S_th).
        #[arg(long)]
        s_th: Option<u8>,
        /// Override the initial value.
        #[arg(long)]
        initial: Option<u8>,
    },
    /// List maps.
    List {
        #[arg(long)]
        server: String,
    },
    /// Describe a map.
    Get {
        #[arg(long)]
        server: String,
        #[arg(long)]
        name: String,
    },
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Print the model's inputs and outputs and whether they satisfy the contract v1; exits
    /// non-zero with every mismatch listed when they do not.
    Inspect {
        #[arg(long)]
        model: PathBuf,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Manage maps.
    Map {
        #[command(subcommand)]
        command: MapCommand,
    },
    /// Upload rasters `[N,3,200,100]` (0/1) at poses (CSV `x,y,yaw`), in file order.
    Upload {
        #[arg(long)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        #[arg(long)]
        rasters: PathBuf,
        /// Vehicle id sent with the uploads.
        #[arg(long, default_value = "hrmap-cli")]
        vehicle_id: String,
        /// Upload ids are PREFIX-ROW; reuse a prefix to make a rerun idempotent
        /// (default: unique per run).
        #[arg(long)]
        id_prefix: Option<String>,
        /// Send rasters bit-packed without zstd.
        #[arg(long)]
        no_zstd: bool,
    },
    /// Write the local prior at each pose: uint8 `[Q,3,200,100]`, 0/1 (`v > S_th`) or raw.
    LocalMap {
        #[arg(long)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Write the raw u8 values instead of 0/1.
        #[arg(long)]
        raw: bool,
    },
    /// Rasterize vectorized elements (JSON, ego metres) into a local raster uint8
    /// `[3,200,100]` of 0/1.
    Rasterize {
        /// `{"elements": [{"class": "divider"|"ped_crossing"|"boundary", "points": [[x, y], ...]}]}`.
        #[arg(long)]
        vectors: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Half width of the strokes, metres.
        #[arg(long, default_value_t = hrmap_core::DEFAULT_HALF_WIDTH_M, allow_negative_numbers = true)]
        half_width: f64,
    },
    /// Write both HRMapNet priors at each pose into DIR: local.npy uint8 `[Q,3,200,100]`,
    /// query_map.npy uint8 `[Q,3,100,50]`, query_cells.npy int64 `[Q,5000]` (-1 = padding).
    Prior {
        #[arg(long)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Chamfer AP of predictions against ground truth (MapTR's protocol): frames.json in,
    /// report.json out.
    Eval {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Replay a dataset's trajectories with simulated vehicles against a server and measure
    /// the map it builds (DIR/report.json, DIR/iou.png, DIR/map.png).
    Replay(Box<replay_args::ReplayArgs>),
    /// Inspect ONNX model files.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
    /// Run HRMapNet (ONNX) at each pose with the server's priors; write predictions.json.
    Infer {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        /// DIR with images.npy [Q,N_cam,3,H,W] (and optionally ego2img.npy); black images
        /// with the default rig when absent.
        #[arg(long)]
        images: Option<PathBuf>,
        /// Keep (instance, class) pairs scoring above this.
        #[arg(long, default_value_t = hrmap_client::onnx::DEFAULT_SCORE_THRESHOLD, allow_negative_numbers = true)]
        score_threshold: f32,
        /// cpu or cuda (CUDA falls back to CPU with the reason printed when it cannot run).
        #[arg(long, default_value = "cpu")]
        device: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write raw values of global pixels: uint8 `[3,H,W]`, element `[k, j-J0, i-I0]`.
    Region {
        #[arg(long)]
        server: String,
        #[arg(long)]
        map: String,
        /// First pixel, `I0,J0` (may be negative).
        #[arg(long, allow_hyphen_values = true)]
        origin: String,
        /// Size in pixels, `W,H`.
        #[arg(long)]
        size: String,
        #[arg(long)]
        out: PathBuf,
    },
}

fn pair<T: std::str::FromStr>(flag: &str, s: &str) -> anyhow::Result<(T, T)> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if let [a, b] = parts[..] {
        if let (Ok(a), Ok(b)) = (a.parse(), b.parse()) {
            return Ok((a, b));
        }
    }
    bail!("--{flag} expects two integers 'A,B', got '{s}'")
}

async fn connect(server: &str) -> anyhow::Result<MapConnection> {
    Ok(MapConnection::connect(server).await?)
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(cli)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Map { command } => map_command(command).await?,
        Command::Upload {
            server,
            map,
            poses,
            rasters,
            vehicle_id,
            id_prefix,
            no_zstd,
        } => {
            let id_prefix = id_prefix.unwrap_or_else(|| {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos());
                format!("{vehicle_id}-{now}-{}", std::process::id())
            });
            let options = UploadOptions {
                vehicle_id,
                id_prefix,
                compress: !no_zstd,
                retry: RetryPolicy::default(),
            };
            let mut conn = connect(&server).await?;
            let s = commands::upload_files(&mut conn, &map, &poses, &rasters, &options)
                .await
                .context("upload failed")?;
            println!(
                "uploaded {} rasters to map '{map}' ({} applied, {} duplicates)",
                s.applied + s.duplicates,
                s.applied,
                s.duplicates
            );
        }
        Command::LocalMap {
            server,
            map,
            poses,
            out,
            raw,
        } => {
            let poses = read_poses(&poses)?;
            let mut conn = connect(&server).await?;
            let data = commands::local_map(&mut conn, &map, &poses, raw).await?;
            npy::write(
                &out,
                &[poses.len(), CHANNELS, LOCAL_ROWS, LOCAL_COLS],
                Dtype::U8,
                &data,
            )?;
            println!("wrote {} local maps to {}", poses.len(), out.display());
        }
        Command::Replay(args) => replay_args::run(*args).await?,
        Command::Eval { input, out } => {
            let report = commands::eval_file(&input, &out)?;
            println!(
                "mAP {:.4} over {} frames; wrote {}",
                report["mAP"].as_f64().unwrap_or(0.0),
                report["frames"],
                out.display()
            );
        }
        Command::Model {
            command: ModelCommand::Inspect { model },
        } => {
            let report = commands::inspect(&model)?;
            println!("model {}", model.display());
            for t in &report.inputs {
                println!("  input  {t}");
            }
            for t in &report.outputs {
                println!("  output {t}");
            }
            if report.problems.is_empty() {
                println!("satisfies the model contract v1");
            } else {
                bail!(
                    "{} does not satisfy the model contract v1:\n  - {}",
                    model.display(),
                    report.problems.join("\n  - ")
                );
            }
        }
        Command::Infer {
            model,
            server,
            map,
            poses,
            images,
            score_threshold,
            device,
            out,
        } => {
            let poses = read_poses(&poses)?;
            let options = commands::InferOptions {
                model,
                images,
                onnx: hrmap_client::onnx::OnnxOptions {
                    score_threshold,
                    execution: commands::execution(&device)?,
                    intra_threads: None,
                },
            };
            let mut conn = connect(&server).await?;
            let (predictions, fallback) =
                commands::infer(&mut conn, &map, &poses, &options).await?;
            if let Some(reason) = fallback {
                eprintln!("warning: {reason}");
            }
            let json = serde_json::to_string(&predictions)?;
            std::fs::write(&out, json)
                .with_context(|| format!("cannot write {}", out.display()))?;
            let n: usize = predictions.frames.iter().map(|f| f.elements.len()).sum();
            println!(
                "wrote {n} elements for {} poses to {}",
                poses.len(),
                out.display()
            );
        }
        Command::Rasterize {
            vectors,
            out,
            half_width,
        } => {
            let (raster, n) = commands::rasterize_file(&vectors, half_width)?;
            npy::write(
                &out,
                &[CHANNELS, LOCAL_ROWS, LOCAL_COLS],
                Dtype::U8,
                raster.as_slice(),
            )?;
            println!("rasterized {n} elements to {}", out.display());
        }
        Command::Prior {
            server,
            map,
            poses,
            out,
        } => {
            let poses = read_poses(&poses)?;
            let mut conn = connect(&server).await?;
            let p = commands::priors(&mut conn, &map, &poses).await?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let q = poses.len();
            npy::write(
                &out.join("local.npy"),
                &[q, CHANNELS, LOCAL_ROWS, LOCAL_COLS],
                Dtype::U8,
                &p.local,
            )?;
            npy::write(
                &out.join("query_map.npy"),
                &[q, CHANNELS, QUERY_ROWS, QUERY_COLS],
                Dtype::U8,
                &p.query_map,
            )?;
            let cells: Vec<u8> = p.query_cells.iter().flat_map(|c| c.to_le_bytes()).collect();
            npy::write(
                &out.join("query_cells.npy"),
                &[q, QUERY_CELLS],
                Dtype::I64,
                &cells,
            )?;
            println!("wrote priors of {q} poses to {}", out.display());
        }
        Command::Region {
            server,
            map,
            origin,
            size,
            out,
        } => {
            let (i0, j0): (i64, i64) = pair("origin", &origin)?;
            let (w, h): (u32, u32) = pair("size", &size)?;
            let mut conn = connect(&server).await?;
            let data = commands::region(&mut conn, &map, i0, j0, w, h).await?;
            npy::write(&out, &[CHANNELS, h as usize, w as usize], Dtype::U8, &data)?;
            println!("wrote region {w}x{h} at ({i0}, {j0}) to {}", out.display());
        }
    }
    Ok(())
}

async fn map_command(command: MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Create {
            server,
            name,
            policy,
            s_plus,
            s_minus,
            s_th,
            initial,
        } => {
            let kind = match policy {
                PolicyArg::Paper => PolicyKind::Paper,
                PolicyArg::Hrmapnet => PolicyKind::Hrmapnet,
            };
            let mut p = Policy::default_for(kind);
            p.params.s_plus = s_plus.unwrap_or(p.params.s_plus);
            p.params.s_minus = s_minus.unwrap_or(p.params.s_minus);
            p.params.s_th = s_th.unwrap_or(p.params.s_th);
            p.params.initial = initial.unwrap_or(p.params.initial);
            p.validate_for_new_map()?;
            let info = connect(&server).await?.create_map(&name, &p).await?;
            println!(
                "created map '{}' with policy {}",
                info.name,
                describe(&info.policy)
            );
        }
        MapCommand::List { server } => {
            for m in connect(&server).await?.list_maps().await? {
                if let Some(reason) = &m.quarantined {
                    println!("{}\tquarantined: {reason}", m.name);
                    continue;
                }
                println!(
                    "{}\t{}\tuploads={}\ttiles={}",
                    m.name,
                    describe(&m.policy),
                    m.uploads,
                    m.tiles
                );
            }
        }
        MapCommand::Get { server, name } => {
            let m = connect(&server).await?.get_map(&name).await?;
            println!(
                "{}\t{}\tuploads={}\ttiles={}\tlast_seq={}",
                m.name,
                describe(&m.policy),
                m.uploads,
                m.tiles,
                m.last_seq
            );
        }
    }
    Ok(())
}

fn describe(p: &Policy) -> String {
    let q = &p.params;
    format!(
        "{} (initial={} s_plus={} s_minus={} s_th={} v_min={} v_max={})",
        p.kind.as_str(),
        q.initial,
        q.s_plus,
        q.s_minus,
        q.s_th,
        q.v_min,
        q.v_max
    )
}
