//! `hrmap infer` and `hrmap model inspect` end to end: a real server, the real CLI, the
//! committed tiny model in ONNX Runtime. The map the server holds changes the predictions.
//! Needs `ORT_DYLIB_PATH` (`scripts/test` sets it); without it the tests fail and say how to set it.

use std::path::{Path, PathBuf};
use std::process::Command;

use hrmap_cli::formats::npy::{self, Dtype};
use hrmap_core::Pose2;
use hrmap_e2e::{bin_path, hrmap, hrmap_ok, random_raster, runtime, write_inputs, ServerProcess};

fn model_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("model")
}

fn predictions(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn scores(p: &serde_json::Value) -> Vec<f64> {
    p["frames"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| {
            f["elements"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| e["score"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn infer_follows_the_map_and_inspect_checks_the_contract() {
    hrmap_e2e::require_onnx_runtime();
    let tiny = model_dir().join("hrmapnet-tiny.onnx");
    let tiny = tiny.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    let url = server.url();
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "town", "--policy", "paper",
    ]);
    let poses: Vec<Pose2> = (0..3)
        .map(|n| Pose2::new(n as f64 * 10.0, 5.0, 0.2).unwrap())
        .collect();
    let rasters: Vec<_> = (0..3).map(|s| random_raster(s + 7, 300)).collect();
    let (poses_csv, rasters_npy) = write_inputs(dir.path(), &poses, &rasters);
    let pc = poses_csv.to_str().unwrap();
    let out = |name: &str| dir.path().join(name);
    // `hrmap infer` on the test's model, server, map and poses, writing `out(name)`.
    let infer_run = |name: &str, extra: &[&str]| {
        let o = out(name);
        let mut args = vec![
            "infer", "--model", tiny, "--server", &url, "--map", "town", "--poses", pc,
        ];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", o.to_str().unwrap()]);
        hrmap(&args)
    };
    let infer = |name: &str, extra: &[&str]| {
        let r = infer_run(name, extra);
        assert!(
            r.status.success(),
            "hrmap infer {extra:?}: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        predictions(&out(name))
    };

    // Empty map; threshold 0 keeps every (instance, class) pair: 10 x 3 per frame.
    let before = infer("before.json", &["--score-threshold", "0"]);
    let frames = before["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[1]["pose"], serde_json::json!([10.0, 5.0, 0.2]));
    for f in frames {
        let elements = f["elements"].as_array().unwrap();
        assert_eq!(elements.len(), 30);
        for e in elements {
            assert!(["divider", "ped_crossing", "boundary"].contains(&e["class"].as_str().unwrap()));
            assert_eq!(e["points"].as_array().unwrap().len(), 20);
        }
        let s: Vec<f64> = elements
            .iter()
            .map(|e| e["score"].as_f64().unwrap())
            .collect();
        assert!(s.windows(2).all(|w| w[0] >= w[1]), "highest score first");
    }
    // The default threshold (0.4) keeps exactly the pairs of the threshold-0 run above it (a
    // random model scores low: few or none, so the count, not an `all`, is what is checked).
    let default = infer("default.json", &[]);
    let mut kept = scores(&default);
    let mut expected: Vec<f64> = scores(&before).into_iter().filter(|&s| s > 0.4).collect();
    kept.sort_by(f64::total_cmp);
    expected.sort_by(f64::total_cmp);
    assert_eq!(kept, expected);

    // The server's map changes: so do the predictions.
    hrmap_ok(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "town",
        "--poses",
        pc,
        "--rasters",
        rasters_npy.to_str().unwrap(),
    ]);
    let after = infer("after.json", &["--score-threshold", "0"]);
    let (a, b) = (scores(&before), scores(&after));
    assert_eq!(a.len(), b.len());
    let changed = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| (*x - *y).abs() > 1e-6)
        .count();
    assert!(changed > 0, "the map changed nothing");
    assert_eq!(
        infer("again.json", &["--score-threshold", "0"]),
        after,
        "deterministic"
    );

    // Images change them too.
    let images_dir = out("images");
    std::fs::create_dir(&images_dir).unwrap();
    let values: Vec<u8> = (0..3 * 2 * 3 * 64 * 128)
        .map(|i| ((i * 37) % 251) as u8)
        .collect();
    npy::write(
        &images_dir.join("images.npy"),
        &[3, 2, 3, 64, 128],
        Dtype::U8,
        &values,
    )
    .unwrap();
    let with_images = infer(
        "images.json",
        &[
            "--score-threshold",
            "0",
            "--images",
            images_dir.to_str().unwrap(),
        ],
    );
    assert_ne!(scores(&with_images), b);

    // CUDA on this machine: a warning with the reason, CPU results.
    let r = infer_run("cuda.json", &["--score-threshold", "0", "--device", "cuda"]);
    assert!(r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains("warning: CUDA execution provider unavailable, running on CPU"),
        "{stderr}"
    );
    assert_eq!(predictions(&out("cuda.json")), after);

    // Failed runs below write nothing.
    let nowhere_path = out("nowhere.json");
    let nowhere = nowhere_path.to_str().unwrap();

    // No runtime library: a clear error naming the variable.
    let r = Command::new(bin_path("hrmap"))
        .args([
            "infer", "--model", tiny, "--server", &url, "--map", "town", "--poses", pc, "--out",
            nowhere,
        ])
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains("ORT_DYLIB_PATH is not set") && stderr.contains("scripts/ort-lib"),
        "{stderr}"
    );
    // A file that is not ONNX Runtime, a path that does not exist: the same kind of error.
    for (value, want) in [
        (
            model_dir().join("README.md").display().to_string(),
            "is not a usable ONNX Runtime library",
        ),
        (
            "/nonexistent/libonnxruntime.so".to_string(),
            "is not a file",
        ),
    ] {
        let r = Command::new(bin_path("hrmap"))
            .args(["model", "inspect", "--model", tiny])
            .env("ORT_DYLIB_PATH", &value)
            .output()
            .unwrap();
        assert!(!r.status.success());
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            stderr.contains(want) && stderr.contains("scripts/ort-lib"),
            "{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    // Bad images: wrong shape.
    npy::write(
        &images_dir.join("images.npy"),
        &[1, 2, 3, 64, 128],
        Dtype::U8,
        &values[..49152],
    )
    .unwrap();
    let r = infer_run("nowhere.json", &["--images", images_dir.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&r.stderr).contains("[3, 2, 3, 64, 128]"));
    assert!(!nowhere_path.exists(), "a failed infer wrote predictions");

    // inspect: the good model passes, the bad one lists every problem and fails.
    let good = hrmap_ok(&["model", "inspect", "--model", tiny]);
    assert!(
        good.contains("input  images Float32 [1, 2, 3, 64, 128]"),
        "{good}"
    );
    assert!(
        good.contains("output points Float32 [1, 10, 20, 2]"),
        "{good}"
    );
    assert!(good.contains("satisfies the model contract v1"), "{good}");
    let bad = model_dir().join("testdata/bad-contract.onnx");
    let r = hrmap(&["model", "inspect", "--model", bad.to_str().unwrap()]);
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    for want in [
        "missing input 'prior_mask'",
        "input 'prior_pos': element type Int32, expected Int64",
        "unexpected input 'extra'",
    ] {
        assert!(stderr.contains(want), "{want}: {stderr}");
    }
}

#[test]
fn a_vehicle_runs_the_whole_loop_with_the_onnx_model() {
    use hrmap_client::onnx::{CameraFrame, OnnxOptions, OnnxPerception};
    use hrmap_client::{DriveConfig, MapConnection, Vehicle};
    use hrmap_core::PolicyKind;

    hrmap_e2e::require_onnx_runtime();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("loop.db"), &[]);
    let rt = runtime();
    rt.block_on(async {
        let url = server.url();
        let mut admin = MapConnection::builder(&url).connect().await.unwrap();
        admin
            .admin()
            .create_map_default("loop", PolicyKind::Paper)
            .await
            .unwrap();
        // Threshold 0: every (instance, class) pair is an element, so every frame uploads lines.
        let options = OnnxOptions {
            score_threshold: 0.0,
            ..OnnxOptions::default()
        };
        let model = OnnxPerception::load(&model_dir().join("hrmapnet-tiny.onnx"), options).unwrap();
        let spec = model.spec();
        let frame = CameraFrame::zeros(spec.num_cams, spec.image_h, spec.image_w);
        let conn = MapConnection::builder(&url).connect().await.unwrap();
        // Every frame an upload: the test counts them.
        let mut every_frame = DriveConfig::new("loop", "car-onnx");
        every_frame.strategy = hrmap_client::upload::UploadStrategy::EveryFrame;
        let mut vehicle = Vehicle::connect(conn, model, every_frame).await.unwrap();
        for n in 0..4 {
            let pose = Pose2::new(n as f64 * 5.0, 0.0, 0.0).unwrap();
            let report = vehicle.step(&frame, pose, n).await.unwrap();
            assert_eq!(report.elements, 30, "{report:?}");
            assert!(report.timings.perceive > report.timings.rasterize);
            assert!(vehicle.last_raster().as_slice().contains(&1));
        }
        let stats = vehicle.shutdown(std::time::Duration::from_secs(30)).await;
        assert_eq!((stats.accepted, stats.applied), (4, 4), "{stats:?}");
        assert_eq!(admin.get_map("loop").await.unwrap().uploads, 4);
    });
}
