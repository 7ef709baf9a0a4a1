//! Running `hrmap replay` from the end-to-end tests, and the paths of the committed data.

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

use crate::hrmap;

/// Noisy perception with correlated errors as `scripts/crowd-gain` runs it: misses for a
/// whole pass, lasting false positives, a per-pass localization bias of 0.2 m and 0.005 rad
/// and a 0.01 m walk.
pub const CORRELATED_NOISE: [&str; 10] = [
    "--perception",
    "noisy",
    "--noise-model",
    "correlated",
    "--loc-bias-m",
    "0.2",
    "--loc-bias-rad",
    "0.005",
    "--loc-walk-m",
    "0.01",
];

/// The path of `tests/data/REL`.
pub fn test_data(rel: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
        .to_str()
        .expect("a UTF-8 path")
        .to_owned()
}

/// `hrmap replay --dataset DATASET --root ROOT --server URL --map MAP --out OUT --quiet ARGS`,
/// with `--policy paper` unless ARGS name a policy and `--upload-strategy every-frame` unless
/// they name a strategy: the replay tests measure the paper rule and every-frame uploads (the
/// tool's defaults before they became `evidence` and compact votes) against the other
/// configurations. [`replay_defaults`] runs with the tool's own defaults.
pub fn replay(
    url: &str,
    map: &str,
    out: &Path,
    dataset: &str,
    root: &str,
    args: &[&str],
) -> Output {
    let mut all: Vec<&str> = Vec::new();
    if !args.contains(&"--policy") {
        all.extend(["--policy", "paper"]);
    }
    if !args.contains(&"--upload-strategy") {
        all.extend(["--upload-strategy", "every-frame"]);
    }
    all.extend_from_slice(args);
    replay_defaults(url, map, out, dataset, root, &all)
}

/// `hrmap replay --dataset DATASET --root ROOT --server URL --map MAP --out OUT --quiet ARGS`,
/// nothing else.
pub fn replay_defaults(
    url: &str,
    map: &str,
    out: &Path,
    dataset: &str,
    root: &str,
    args: &[&str],
) -> Output {
    let mut all = vec![
        "replay",
        "--dataset",
        dataset,
        "--root",
        root,
        "--server",
        url,
        "--map",
        map,
        "--out",
        out.to_str().expect("a UTF-8 path"),
        "--quiet",
    ];
    all.extend_from_slice(args);
    hrmap(&all)
}

/// [`replay`], asserting success; returns `OUT/report.json`.
pub fn replay_ok(
    url: &str,
    map: &str,
    out: &Path,
    dataset: &str,
    root: &str,
    args: &[&str],
) -> Value {
    report(replay(url, map, out, dataset, root, args), out, args)
}

/// [`replay_defaults`], asserting success; returns `OUT/report.json`.
pub fn replay_defaults_ok(
    url: &str,
    map: &str,
    out: &Path,
    dataset: &str,
    root: &str,
    args: &[&str],
) -> Value {
    report(
        replay_defaults(url, map, out, dataset, root, args),
        out,
        args,
    )
}

/// `OUT/report.json` of a replay that must have succeeded.
fn report(r: Output, out: &Path, args: &[&str]) -> Value {
    assert!(
        r.status.success(),
        "hrmap replay {args:?}: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}
