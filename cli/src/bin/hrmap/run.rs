//! Runs a parsed `hrmap` command: calls the library function behind it and prints the outcome.

use anyhow::{bail, Context};
use hrmap_cli::commands::{self, UploadOptions};
use hrmap_cli::formats::npy::{self, Dtype};
use hrmap_cli::formats::read_poses;
use hrmap_client::upload::RetryPolicy;
use hrmap_client::MapConnection;
use hrmap_core::{CHANNELS, LOCAL_COLS, LOCAL_ROWS, QUERY_CELLS, QUERY_COLS, QUERY_ROWS};

use crate::args::{Cli, Command, ModelCommand};
use crate::{loadtest_args, map_cmd, replay_args};

/// Two comma-separated numbers, `A,B`, of the flag `--flag`.
fn pair<T: std::str::FromStr>(flag: &str, s: &str) -> anyhow::Result<(T, T)> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if let [a, b] = parts[..] {
        if let (Ok(a), Ok(b)) = (a.parse(), b.parse()) {
            return Ok((a, b));
        }
    }
    bail!("--{flag} expects two integers 'A,B', got '{s}'")
}

/// Connects to the server at `server`.
pub async fn connect(server: &str) -> anyhow::Result<MapConnection> {
    Ok(hrmap_cli::connect(server).await?)
}

/// Runs one command.
pub async fn run(cli: Cli) -> anyhow::Result<()> {
    let mut options = hrmap_client::connection::ConnectOptions::from_files(
        cli.ca_cert.as_deref(),
        cli.client_cert.as_deref(),
        cli.client_key.as_deref(),
    )?;
    options.token = cli.token;
    hrmap_cli::set_options(options);
    match cli.command {
        Command::Map { command } => map_cmd::run(command).await?,
        Command::Upload {
            server,
            map,
            poses,
            rasters,
            vehicle_id,
            id_prefix,
            no_zstd,
            upload_strategy,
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
                strategy: match upload_strategy.as_str() {
                    "every-frame" => hrmap_client::upload::UploadStrategy::EveryFrame,
                    _ => {
                        anyhow::ensure!(
                            !no_zstd,
                            "--no-zstd goes with --upload-strategy every-frame"
                        );
                        hrmap_client::upload::UploadStrategy::default()
                    }
                },
            };
            let mut conn = connect(&server).await?;
            let s = commands::upload_files(&mut conn, &map, &poses, &rasters, &options)
                .await
                .context("upload failed")?;
            println!(
                "uploaded {} rasters to map '{map}' in {} uploads ({} applied, {} duplicates)",
                s.rows,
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
        Command::Render {
            dataset,
            root,
            seed,
            rig,
            preset,
            every_m,
            max_frames,
            quiet,
            out,
        } => {
            let options = hrmap_cli::commands::RenderOptions {
                rig,
                preset,
                seed,
                every_m,
                max_frames,
                out: out.clone(),
                progress: !quiet,
            };
            // Settings first: a bad one is refused before any source is read.
            hrmap_cli::commands::render_check(&options)?;
            let source = match (dataset.as_str(), &root) {
                ("world", None) => hrmap_cli::datasets::world::world_source(seed)?,
                ("world", Some(_)) => {
                    anyhow::bail!("--dataset world is generated from --seed; it takes no --root")
                }
                (_, Some(root)) => dataset_source(&dataset, root)?,
                (_, None) => anyhow::bail!("--dataset {dataset} needs --root"),
            };
            let s = hrmap_cli::commands::render_dataset(&source, &options)?;
            println!(
                "rendered {} frames of {} cameras at {}x{} ({:.1} frames/s); wrote {}",
                s.frames,
                s.shape.0,
                s.shape.2,
                s.shape.1,
                s.render_fps,
                out.display()
            );
        }
        Command::Trajectory {
            dataset,
            root,
            every,
        } => {
            anyhow::ensure!(every >= 1, "--every must be at least 1");
            let source = dataset_source(&dataset, &root)?;
            println!("x,y,yaw");
            for t in &source.trajectories {
                for p in t.poses.iter().step_by(every) {
                    println!("{:?},{:?},{:?}", p.pose.x_m, p.pose.y_m, p.pose.yaw_rad);
                }
            }
        }
        Command::CompareOfficial { dataset, root, out } => {
            let source = dataset_source(&dataset, &root)?;
            let c = hrmap_cli::replay::compare_official(&source, 100_000_000)?;
            println!(
                "{} uploads over {} pixels: {:.2}% of values equal; {} pixels never written by the official update ({:.0} holes and {:.0} colliding cells per upload)",
                c.uploads,
                c.covered_pixels,
                100.0 * c.equal_fraction,
                c.never_written,
                c.holes_per_upload,
                c.colliding_cells_per_upload
            );
            for a in &c.prior_iou {
                println!(
                    "{}: prior IoU between the maps {:.4}; against GT HRMap {:.4}, official {:.4}",
                    a.class, a.between_maps, a.hrmap_vs_gt, a.official_vs_gt
                );
            }
            if let Some(out) = out {
                std::fs::write(&out, serde_json::to_string_pretty(&c)? + "\n")?;
            }
        }
        Command::Loadtest(args) => loadtest_args::run(*args).await?,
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

/// The trajectories (and maps) of `--dataset DATASET --root ROOT`, every scene.
fn dataset_source(
    dataset: &str,
    root: &std::path::Path,
) -> anyhow::Result<hrmap_cli::replay::ReplaySource> {
    Ok(match dataset {
        "av2" => hrmap_cli::replay::av2_source(root)?,
        "nuscenes" => hrmap_cli::replay::nuscenes_source(root, None, None, None, None)?,
        other => anyhow::bail!("--dataset {other}: av2 or nuscenes"),
    })
}
