//! `hrmap render` and replays with cameras end to end: the real CLI writing a data set from
//! the committed Argoverse 2 log and from a generated world, its bad inputs refused before
//! anything is written, the committed tiny model in ONNX Runtime seeing rendered frames
//! (its predictions differ from those on black frames), and `hrmap replay --camera
//! render:urban` reporting Chamfer AP per pass and the vehicle loop's speed; a rendered set
//! read by `hrmap infer` as it is.
//! The ONNX tests need `ORT_DYLIB_PATH` (`scripts/test` sets it).

use std::path::{Path, PathBuf};

use hrmap_cli::formats::npy;
use hrmap_e2e::{hrmap, hrmap_ok, ServerProcess};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn av2_log() -> String {
    repo()
        .join("tests/data/av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
        .display()
        .to_string()
}

fn tiny_model() -> String {
    repo()
        .join("model/hrmapnet-tiny.onnx")
        .display()
        .to_string()
}

/// `hrmap render --dataset av2 --root LOG --quiet --out OUT EXTRA...` of the committed log.
fn render_log(out: &Path, extra: &[&str]) -> std::process::Output {
    let (log, out) = (av2_log(), out.display().to_string());
    let mut args = vec![
        "render",
        "--dataset",
        "av2",
        "--root",
        &log,
        "--quiet",
        "--out",
        &out,
    ];
    args.extend_from_slice(extra);
    hrmap(&args)
}

/// [`render_log`], which must succeed.
fn render_log_ok(out: &Path, extra: &[&str]) {
    let o = render_log(out, extra);
    assert!(
        o.status.success(),
        "hrmap render {extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn render_writes_the_data_set_layout_from_a_log_and_a_generated_world() {
    let dir = tempfile::tempdir().unwrap();
    for (dataset, root, rig, n_cam, h, w) in [
        ("av2", Some(av2_log()), "tiny", 2, 64, 128),
        ("world", None, "ring:6:64x128", 6, 64, 128),
    ] {
        let out = dir.path().join(dataset);
        let out_s = out.display().to_string();
        let mut args = vec![
            "render",
            "--dataset",
            dataset,
            "--rig",
            rig,
            "--every-m",
            "10",
        ];
        if let Some(r) = &root {
            args.extend(["--root", r.as_str()]);
        }
        args.extend(["--max-frames", "6", "--quiet", "--out", out_s.as_str()]);
        let stdout = hrmap_ok(&args);
        assert!(stdout.contains("rendered 6 frames"), "{stdout}");
        let images = npy::read(&out.join("images.npy")).unwrap();
        assert_eq!(images.shape, vec![6, n_cam, 3, h, w]);
        assert_eq!(images.dtype, npy::Dtype::U8);
        // Real pictures: neither blank nor saturated.
        let distinct: std::collections::BTreeSet<u8> = images.data.iter().copied().collect();
        assert!(distinct.len() > 100, "{} distinct values", distinct.len());
        let ego2img = npy::read(&out.join("ego2img.npy")).unwrap();
        assert_eq!(ego2img.shape, vec![6, n_cam, 4, 4]);
        let m = ego2img.to_f32().unwrap();
        let rig = hrmap_render::Rig::by_name(rig).unwrap();
        assert_eq!(&m[..16 * n_cam], rig.ego2img_f32().as_slice());
        let poses = std::fs::read_to_string(out.join("poses.csv")).unwrap();
        let rows: Vec<&str> = poses.lines().collect();
        assert_eq!(rows[0], "timestamp_ns,x_m,y_m,yaw_rad");
        assert_eq!(rows.len(), 7);
        let gt = json(&out.join("gt.json"));
        let frames = gt["frames"].as_array().unwrap();
        assert_eq!(frames.len(), 6);
        let elements: usize = frames
            .iter()
            .map(|f| f["elements"].as_array().unwrap().len())
            .sum();
        assert!(elements > 0, "the ground truth has elements");
        let meta = json(&out.join("meta.json"));
        assert_eq!(meta["format"], "hrmap-render-v1");
        assert_eq!(meta["preset"], "urban");
        assert_eq!(meta["frames"], 6);
        assert!(out.join("preview.png").metadata().unwrap().len() > 1000);
    }
    // The same command gives the same bytes.
    let again = dir.path().join("again");
    render_log_ok(&again, &["--every-m", "10", "--max-frames", "6"]);
    assert_eq!(
        std::fs::read(again.join("images.npy")).unwrap(),
        std::fs::read(dir.path().join("av2/images.npy")).unwrap()
    );
}

#[test]
fn render_refuses_bad_input_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // An Argoverse 2 log whose map has nothing to draw.
    let empty = dir.path().join("empty-log");
    std::fs::create_dir_all(empty.join("map")).unwrap();
    std::fs::copy(
        Path::new(&av2_log()).join("city_SE3_egovehicle.feather"),
        empty.join("city_SE3_egovehicle.feather"),
    )
    .unwrap();
    std::fs::write(
        empty.join("map/log_map_archive_x____PIT_city_1.json"),
        r#"{"lane_segments": {}, "pedestrian_crossings": {}, "drivable_areas": {}}"#,
    )
    .unwrap();
    let log = av2_log();
    let empty_s = empty.display().to_string();
    for (args, expected) in [
        (vec!["--preset", "rainy"], "unknown preset 'rainy'"),
        (vec!["--rig", "fisheye"], "unknown rig 'fisheye'"),
        (
            vec!["--every-m", "0"],
            "--every-m 0 must be a positive distance",
        ),
        (vec!["--every-m", "nan"], "must be a positive distance"),
        (vec!["--dataset-root-empty"], "no element"),
    ] {
        let out = dir.path().join("out");
        let mut all = vec![
            "render",
            "--dataset",
            "av2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        if args == ["--dataset-root-empty"] {
            all.extend(["--root", empty_s.as_str()]);
        } else {
            all.extend(["--root", log.as_str()]);
            all.extend(args.iter().copied());
        }
        let o = hrmap(&all);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{all:?} succeeded");
        assert!(stderr.contains(expected), "{all:?}: {stderr}");
        assert!(!out.exists(), "{all:?} wrote {}", out.display());
    }
    // A folder that already holds a data set is not overwritten.
    let done = dir.path().join("done");
    render_log_ok(&done, &["--max-frames", "1"]);
    let before = std::fs::read(done.join("images.npy")).unwrap();
    let o = render_log(&done, &["--max-frames", "1", "--seed", "9"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("already holds a data set"));
    assert_eq!(std::fs::read(done.join("images.npy")).unwrap(), before);
}

#[test]
fn the_model_sees_rendered_frames() {
    hrmap_e2e::require_onnx_runtime();
    use hrmap_client::onnx::{CameraFrame, OnnxOptions, OnnxPerception};
    let source = hrmap_cli::replay::av2_source(Path::new(&av2_log())).unwrap();
    // Every (instance, class) pair kept, so the comparison sees all the model's outputs.
    let options = OnnxOptions {
        score_threshold: 0.0,
        ..OnnxOptions::default()
    };
    let mut model = OnnxPerception::load(Path::new(&tiny_model()), options).unwrap();
    let spec = model.spec();
    let look = hrmap_render::Look::urban();
    let world = hrmap_cli::replay::camera::CameraWorld {
        drivable: source.drivable.clone(),
        paint: source.paint.clone(),
    };
    let scene = hrmap_cli::replay::camera::scene_of(&source.elements, &world, &look, 1).unwrap();
    let rig = hrmap_render::Rig::for_model(spec.num_cams, spec.image_h, spec.image_w);
    assert_eq!(rig.name, "tiny");
    let renderer = hrmap_render::Renderer {
        scene,
        rig,
        look,
        seed: 1,
        threads: 1,
    };
    let pose = source.trajectories[0].poses[0].pose;
    let f = renderer.frame(&pose, 0);
    let rendered = CameraFrame::new(f.num_cams, f.height, f.width, f.images, f.ego2img).unwrap();
    let black = CameraFrame::zeros(spec.num_cams, spec.image_h, spec.image_w);
    assert_eq!(
        black.ego2img, rendered.ego2img,
        "the tiny rig is the client's default rig"
    );
    let priors = hrmap_core::Priors::new(spec.prior_cells).unwrap();
    let mut outputs = |frame: &CameraFrame| -> Vec<f64> {
        model
            .predict(frame, &priors)
            .unwrap()
            .iter()
            .flat_map(|e| {
                std::iter::once(f64::from(e.score))
                    .chain(e.element.points_ego_m.iter().flatten().copied())
            })
            .collect()
    };
    let on_black = outputs(&black);
    let on_rendered = outputs(&rendered);
    assert!(!on_black.is_empty() && on_black.len() == on_rendered.len());
    let diff = on_black
        .iter()
        .zip(&on_rendered)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        diff > 1e-4,
        "the images reached the model (largest change {diff})"
    );
}

#[test]
fn replay_with_a_rendered_camera_reports_ap_per_pass() {
    hrmap_e2e::require_onnx_runtime();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("db.sqlite"), &[]);
    let url = server.url();
    let out = dir.path().join("replay");
    let model = format!("model:{}", tiny_model());
    let o = hrmap_e2e::replay_defaults(
        &url,
        "cameras",
        &out,
        "av2",
        &av2_log(),
        &[
            "--perception",
            &model,
            "--camera",
            "render:urban",
            "--passes",
            "2",
            "--ap-every",
            "3",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&out.join("report.json"));
    let passes = report["passes"].as_array().unwrap();
    assert_eq!(passes.len(), 2);
    for p in passes {
        let ap = &p["chamfer_ap"];
        assert!(ap["frames"].as_u64().unwrap() > 0, "{p}");
        assert!(ap["mAP"].as_f64().unwrap().is_finite());
    }
    let vl = &report["vehicle_loop"];
    assert_eq!(vl["camera"], "render:urban");
    assert!(vl["frames_per_s"].as_f64().unwrap() > 0.0);
    assert!(vl["render_ms_per_frame"].as_f64().unwrap() > 0.0);
    assert!(vl["inference_ms_per_frame"].as_f64().unwrap() > 0.0);

    // A rig that does not match the model is refused before the first frame, naming both;
    // so are a camera without a model and an unknown preset.
    for (args, expected) in [
        (
            vec![
                "--perception",
                model.as_str(),
                "--camera",
                "render:urban",
                "--rig",
                "nuscenes",
            ],
            "rig 'nuscenes' has 6 cameras of 480 x 800; the model takes 2 cameras of 64 x 128",
        ),
        (
            vec!["--camera", "render:urban"],
            "--camera renders frames for a model",
        ),
        (
            vec!["--perception", model.as_str(), "--camera", "render:rainy"],
            "unknown preset 'rainy'",
        ),
    ] {
        let o = hrmap_e2e::replay_defaults(
            &url,
            "refused",
            &dir.path().join("no"),
            "av2",
            &av2_log(),
            &args,
        );
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && stderr.contains(expected),
            "{args:?}: {stderr}"
        );
    }
    let maps = hrmap_ok(&["map", "list", "--server", &url]);
    assert!(!maps.contains("refused"), "nothing was created: {maps}");

    // A rendered data set goes to `hrmap infer` as it is: its poses.csv and its folder.
    let set = dir.path().join("set");
    render_log_ok(&set, &["--every-m", "20", "--max-frames", "3"]);
    let predictions = dir.path().join("predictions.json");
    hrmap_ok(&[
        "infer",
        "--model",
        &tiny_model(),
        "--server",
        &url,
        "--map",
        "cameras",
        "--poses",
        set.join("poses.csv").to_str().unwrap(),
        "--images",
        set.to_str().unwrap(),
        "--out",
        predictions.to_str().unwrap(),
    ]);
    assert_eq!(json(&predictions)["frames"].as_array().unwrap().len(), 3);
}
