//! `hrmap replay` on the real Argoverse 2 sensor log (tests/data) against a real server
//! process, oracle perception: the map the vehicles build is measured against the ground truth.

use std::path::PathBuf;

use hrmap_e2e::{hrmap, hrmap_ok, ServerProcess};

#[test]
fn an_oracle_replay_of_the_av2_log_builds_the_map() {
    let log = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede");
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let out = dir.path().join("out");
    let msg = hrmap_ok(&[
        "replay",
        "--dataset",
        "av2",
        "--root",
        log.to_str().unwrap(),
        "--server",
        &url,
        "--map",
        "PIT",
        "--perception",
        "oracle",
        "--vehicles",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(msg.contains("mIoU"), "{msg}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    // 15.9 s at 10 Hz = 155 frames per vehicle; every upload acknowledged.
    assert_eq!(report["frames"], serde_json::json!(310));
    assert_eq!(report["uploads"], serde_json::json!(310));
    let miou = report["miou"].as_f64().unwrap();
    for class in ["divider", "ped_crossing", "boundary"] {
        let iou = report["iou"][class].as_f64().unwrap();
        assert!(iou > 0.7, "{class}: {iou} ({report})");
    }
    assert!(miou > 0.75, "{report}");
    // The map was created with the paper policy.
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "PIT"]);
    assert!(
        info.contains("paper") && info.contains("uploads=310"),
        "{info}"
    );

    // Failed runs below write nothing: their output folder stays absent.
    let nowhere_dir = dir.path().join("nowhere");
    let nowhere = nowhere_dir.to_str().unwrap();

    // Noisy perception with no noise is the oracle; localization error costs mIoU.
    let one = |map: &str, extra: &[&str]| -> f64 {
        let o = dir.path().join(map);
        let mut args = vec![
            "replay",
            "--dataset",
            "av2",
            "--root",
            log.to_str().unwrap(),
            "--server",
            &url,
            "--map",
            map,
            "--out",
            o.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        hrmap_ok(&args);
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(o.join("report.json")).unwrap()).unwrap();
        r["miou"].as_f64().unwrap()
    };
    let oracle = one("o", &["--perception", "oracle"]);
    let zero = one(
        "z",
        &[
            "--perception",
            "noisy",
            "--point-sigma",
            "0",
            "--miss-rate",
            "0",
            "--false-positives",
            "0",
        ],
    );
    assert_eq!(oracle, zero);
    let lost = one(
        "l",
        &[
            "--perception",
            "noisy",
            "--point-sigma",
            "0",
            "--miss-rate",
            "0",
            "--false-positives",
            "0",
            "--sigma-t",
            "0.2",
            "--sigma-r",
            "0.02",
        ],
    );
    assert!(
        lost < oracle - 0.1,
        "oracle {oracle}, with localization error {lost}"
    );
    let r = hrmap(&[
        "replay",
        "--dataset",
        "av2",
        "--root",
        log.to_str().unwrap(),
        "--server",
        &url,
        "--map",
        "x",
        "--perception",
        "noisy",
        "--miss-rate",
        "2",
        "--out",
        nowhere,
    ]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("miss rate"));

    // Bad input: an unknown dataset, a folder that is not a log.
    let r = hrmap(&[
        "replay",
        "--dataset",
        "kitti",
        "--root",
        ".",
        "--server",
        &url,
        "--map",
        "PIT",
        "--out",
        nowhere,
    ]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--dataset kitti"));
    let r = hrmap(&[
        "replay",
        "--dataset",
        "av2",
        "--root",
        dir.path().to_str().unwrap(),
        "--server",
        &url,
        "--map",
        "PIT",
        "--out",
        nowhere,
    ]);
    assert!(
        !r.status.success()
            && String::from_utf8_lossy(&r.stderr).contains("neither an Argoverse 2 sensor log")
    );
    assert!(!nowhere_dir.exists(), "a failed replay wrote its output");
}
