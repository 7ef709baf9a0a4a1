//! `hrmap replay` on every dataset form against a real server process: the Argoverse 2
//! forecasting scenario (its moving vehicles as the fleet), a folder of two sensor logs, the
//! nuScenes fixture dataroot (val / train splits, scene names), and HRMapNet through ONNX
//! Runtime; reports, Chamfer AP, timelines and pictures; bad selections write nothing.

use std::path::{Path, PathBuf};

use hrmap_e2e::{hrmap_ok, replay, replay_ok, test_data as data, ServerProcess};
use serde_json::Value;

const SCENARIO: &str = "av2/forecasting/0a1e6f0a-1817-4a98-b02e-db8c9327d151";

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

fn map_ap(report: &Value) -> f64 {
    report["chamfer_ap"]["mAP"].as_f64().unwrap()
}

#[test]
fn the_forecasting_scenario_fleet_builds_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let scenario = data(SCENARIO);
    let out = dir.path().join("oracle");
    let r = replay_ok(&url, "austin", &out, "av2", &scenario, &["--vehicles", "6"]);
    // The fleet: the AV and the 5 vehicle tracks that move >= 10 m in >= 2 s; their
    // observed steps add up to 532 frames, every one uploaded.
    assert_eq!(r["trajectories"], 6, "{r}");
    assert_eq!(r["frames"], 532, "{r}");
    assert_eq!(r["uploads"], 532, "{r}");
    assert_eq!(r["perception"], "oracle");
    let miou = r["miou"].as_f64().unwrap();
    assert!(miou > 0.8, "{r}");
    for class in ["divider", "ped_crossing", "boundary"] {
        assert!(r["recall"][class].as_f64().unwrap() > 0.99, "{class}: {r}");
        for t in ["0.5", "1.0", "1.5"] {
            assert_eq!(r["chamfer_ap"]["ap"][class][t], 1.0, "{class}@{t}: {r}");
        }
    }
    // The timeline grows to the final state.
    let timeline = r["timeline"].as_array().unwrap();
    assert!(timeline.len() >= 5, "{r}");
    let last = timeline.last().unwrap();
    assert_eq!(last["uploads"], 532);
    assert_eq!(last["miou"].as_f64().unwrap(), miou);
    assert!(timeline[0]["miou"].as_f64().unwrap() < miou);
    assert!(is_png(&out.join("iou.png")) && is_png(&out.join("map.png")));
    assert!(is_png(&out.join("vectors.png")));

    // The paper rule's stickiness is what keeps the oracle below 0.9 (docs/results.md): with a
    // symmetric rule (S- = S+) the same fleet's map scores above it.
    hrmap_ok(&[
        "map",
        "create",
        "--server",
        &url,
        "--name",
        "sym",
        "--policy",
        "paper",
        "--s-minus",
        "30",
    ]);
    let sym = replay_ok(
        &url,
        "sym",
        &dir.path().join("sym"),
        "av2",
        &scenario,
        &["--vehicles", "6"],
    );
    assert!(sym["miou"].as_f64().unwrap() >= 0.9, "{sym}");

    // Noisy perception: lower AP and mIoU, still a map.
    let noisy = replay_ok(
        &url,
        "noisy",
        &dir.path().join("noisy"),
        "av2",
        &scenario,
        &[
            "--vehicles",
            "2",
            "--perception",
            "noisy",
            "--start-interval-ms",
            "300",
        ],
    );
    // The second vehicle started 0.3 s after the first.
    assert!(noisy["wall_s"].as_f64().unwrap() >= 0.3, "{noisy}");
    assert!(map_ap(&noisy) < 0.95 && map_ap(&noisy) > 0.3, "{noisy}");
    assert!(noisy["miou"].as_f64().unwrap() > 0.5, "{noisy}");

    // On a tour every vehicle drives all six tracks: two vehicles, two passes.
    let tour = replay_ok(
        &url,
        "tour",
        &dir.path().join("tour"),
        "av2",
        &scenario,
        &["--vehicles", "2", "--tour", "--ap-every", "0"],
    );
    assert_eq!(tour["frames"], 2 * 532, "{tour}");
    assert_eq!(tour["covered_pixels"], r["covered_pixels"], "{tour}");
}

#[test]
fn a_folder_of_logs_drives_each_log() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let out = dir.path().join("logs");
    let r = replay_ok(
        &url,
        "PIT",
        &out,
        "av2",
        &data("av2/sensor"),
        &["--vehicles", "2", "--ap-every", "0"],
    );
    assert_eq!(r["trajectories"], 2, "{r}");
    // 15.9 s of each log at 10 Hz: 155 + 156 frames (the logs are 4 km apart: two regions).
    assert_eq!(r["frames"], 311, "{r}");
    assert_eq!(r["uploads"], 311, "{r}");
    assert!(r["chamfer_ap"].is_null());
    assert!(r["miou"].as_f64().unwrap() > 0.75, "{r}");
    // More covered pixels than one log alone.
    let one = replay_ok(
        &url,
        "PIT1",
        &dir.path().join("one"),
        "av2",
        &data("av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede"),
        &["--ap-every", "0"],
    );
    assert!(r["covered_pixels"].as_u64() > one["covered_pixels"].as_u64());
}

#[test]
fn nuscenes_scenes_replay_by_split_and_name() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let root = data("nuscenes");
    let r = replay_ok(
        &url,
        "boston",
        &dir.path().join("val"),
        "nuscenes",
        &root,
        &["--split", "val", "--vehicles", "3"],
    );
    // 6 val scenes, 3 driven: 20 s of LIDAR_TOP at 10 Hz each.
    assert_eq!(r["trajectories"], 6, "{r}");
    assert_eq!(r["frames"], 600, "{r}");
    assert_eq!(r["uploads"], 600, "{r}");
    assert!(r["source"].as_str().unwrap().contains("boston-seaport"));
    assert!(r["miou"].as_f64().unwrap() > 0.8, "{r}");
    assert_eq!(map_ap(&r), 1.0, "{r}");

    let t = replay_ok(
        &url,
        "boston-train",
        &dir.path().join("train"),
        "nuscenes",
        &root,
        &[
            "--split",
            "train",
            "--scenes",
            "scene-0806",
            "--ap-every",
            "0",
        ],
    );
    assert_eq!(
        (t["trajectories"].as_u64(), t["frames"].as_u64()),
        (Some(1), Some(200))
    );

    // Bad selections: clear errors, nothing written.
    let nowhere = dir.path().join("nowhere");
    for (args, expect) in [
        (vec!["--split", "val", "--scenes", "scene-0806"], "no scene"),
        (vec!["--scenes", "scene-9999"], "scene-9999"),
        (vec!["--split", "test"], "unknown split"),
        (
            vec!["--location", "singapore-onenorth"],
            "singapore-onenorth",
        ),
    ] {
        let r = replay(&url, "bad", &nowhere, "nuscenes", &root, &args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            !r.status.success() && stderr.contains(expect),
            "{args:?}: {stderr}"
        );
    }
    let r = replay(&url, "bad", &nowhere, "av2", &root, &["--split", "val"]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--split"));
    let r = replay(&url, "bad", &nowhere, "nuscenes", &data("av2"), &[]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("v1.0-"));
    assert!(!nowhere.exists(), "a failed replay wrote its output");
    let maps = hrmap_ok(&["map", "list", "--server", &url]);
    assert!(
        !maps.contains("bad"),
        "a failed replay created its map: {maps}"
    );
}

#[test]
fn a_model_perceives_in_the_replay() {
    hrmap_e2e::require_onnx_runtime();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("model/hrmapnet-tiny.onnx");
    let perception = format!("model:{}", model.display());
    let r = replay_ok(
        &url,
        "austin",
        &dir.path().join("model"),
        "av2",
        &data(SCENARIO),
        &["--perception", &perception, "--score-threshold", "0.3"],
    );
    // One vehicle: the AV's 110 steps, each inferred, rasterized and uploaded.
    assert_eq!(r["frames"], 110, "{r}");
    assert_eq!(r["uploads"], 110, "{r}");
    assert_eq!(r["perception"], perception.as_str());
    // An untrained model on black images: its AP is whatever it is, but it was computed, over
    // the frames that have ground truth.
    assert!(map_ap(&r).is_finite(), "{r}");
    assert_eq!(r["chamfer_ap"]["frames"], 22, "{r}");

    // A file that breaks the contract: the reason, no map, no output.
    let bad = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("model/testdata/bad-contract.onnx");
    let nowhere = dir.path().join("nowhere");
    let r = replay(
        &url,
        "bad",
        &nowhere,
        "av2",
        &data(SCENARIO),
        &["--perception", &format!("model:{}", bad.display())],
    );
    assert!(!r.status.success(), "a broken model replayed");
    assert!(!nowhere.exists());
    let maps = hrmap_ok(&["map", "list", "--server", &url]);
    assert!(!maps.contains("bad"), "{maps}");
}

#[test]
fn a_local_server_is_started_for_the_replay_and_its_kept_map_reopens() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("kept.db");
    let out = dir.path().join("local");
    let db_url = format!("sqlite://{}", db.display());
    let report = replay_ok(
        "local",
        "austin",
        &out,
        "av2",
        &data(SCENARIO),
        &["--db", &db_url],
    );
    assert_eq!(report["uploads"], 110);
    // The replay's server is gone; a new one on the kept database has every upload.
    let server = ServerProcess::start(&db, &[]);
    let info = hrmap_ok(&["map", "get", "--server", &server.url(), "--name", "austin"]);
    assert!(
        info.contains("uploads=110") && info.contains("paper"),
        "{info}"
    );

    // --db without --server local is refused.
    let r = replay(
        &server.url(),
        "x",
        &dir.path().join("nowhere"),
        "av2",
        &data(SCENARIO),
        &["--db", "sqlite://x.db"],
    );
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--db goes with"));
}
