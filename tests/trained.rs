//! The committed trained weights (`model/hrmapnet-tiny-rendered.onnx`) in the real replay on
//! the committed held-out Argoverse 2 log (never trained on): read-only replays
//! (`--upload-strategy none`) on the oracle's map score a higher Chamfer mAP than on an empty
//! map, each above a floor set well below the measured values (docs/results.md "Trained
//! weights"); `--perception model` is those weights with the urban camera; a read-only replay
//! changes nothing on the server.
//! Needs `ORT_DYLIB_PATH` (`scripts/test` sets it).

use std::path::{Path, PathBuf};

use hrmap_e2e::{hrmap_ok, replay_defaults, ServerProcess};

/// Measured on this log by scripts/paper-table (2026-12-20; docs/results.md "Trained
/// weights"): empty map 0.0032, the oracle's map 0.031. Floors well below.
const EMPTY_MAP_FLOOR: f64 = 0.001;
const ORACLE_MAP_FLOOR: f64 = 0.015;

fn av2_log() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
        .display()
        .to_string()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The map's count of applied uploads (`hrmap map get`: `NAME\tPOLICY\tuploads=N\t...`).
fn uploads(url: &str, map: &str) -> u64 {
    let text = hrmap_ok(&["map", "get", "--server", url, "--name", map]);
    let field = text
        .split('\t')
        .find_map(|f| f.strip_prefix("uploads="))
        .unwrap_or_else(|| panic!("no uploads= in {text:?}"));
    field.trim().parse().unwrap()
}

/// A read-only replay of the trained model (`--perception model`: the committed weights with
/// the urban camera) on `map`; returns its report.
fn read_only(url: &str, map: &str, out: &Path) -> serde_json::Value {
    let o = replay_defaults(
        url,
        map,
        out,
        "av2",
        &av2_log(),
        &[
            "--perception",
            "model",
            "--upload-strategy",
            "none",
            "--passes",
            "1",
            "--ap-every",
            "1",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    json(&out.join("report.json"))
}

#[test]
fn the_trained_model_scores_higher_with_the_oracles_map_than_without() {
    hrmap_e2e::require_onnx_runtime();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("db.sqlite"), &[]);
    let url = server.url();
    // The oracle's map: two ground-truth passes.
    let o = replay_defaults(
        &url,
        "oracle",
        &dir.path().join("build"),
        "av2",
        &av2_log(),
        &["--passes", "2", "--ap-every", "0"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = uploads(&url, "oracle");
    assert!(before > 0);

    let with_map = read_only(&url, "oracle", &dir.path().join("oracle"));
    let empty = read_only(&url, "empty", &dir.path().join("empty"));
    for r in [&with_map, &empty] {
        assert_eq!(r["upload_strategy"], "none", "{r}");
        assert_eq!(r["uploads"], 0, "{r}");
        assert_eq!(r["vehicle_loop"]["camera"], "render:urban", "{r}");
        assert!(r["perception"]
            .as_str()
            .unwrap()
            .ends_with("hrmapnet-tiny-rendered.onnx"));
    }
    assert_eq!(uploads(&url, "oracle"), before, "a read-only replay wrote");
    assert_eq!(uploads(&url, "empty"), 0);
    let ap = |r: &serde_json::Value| {
        let ap = &r["passes"][0]["chamfer_ap"];
        assert!(ap["frames"].as_u64().unwrap() > 0, "{r}");
        ap["mAP"].as_f64().unwrap()
    };
    let (with_map, empty) = (ap(&with_map), ap(&empty));
    eprintln!("Chamfer mAP on the held-out log: empty map {empty:.3}, oracle's map {with_map:.3}");
    assert!(empty >= EMPTY_MAP_FLOOR, "empty map {empty}");
    assert!(with_map >= ORACLE_MAP_FLOOR, "oracle's map {with_map}");
    assert!(with_map > empty, "oracle's map {with_map} <= empty {empty}");
}
