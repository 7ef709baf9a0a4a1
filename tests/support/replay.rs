//! Running `hrmap replay` from the end-to-end tests, and the paths of the committed data.

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

use crate::hrmap;

/// The path of `tests/data/REL`.
pub fn test_data(rel: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
        .to_str()
        .expect("a UTF-8 path")
        .to_owned()
}

/// `hrmap replay --dataset DATASET --root ROOT --server URL --map MAP --out OUT --quiet ARGS`.
pub fn replay(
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
    let r = replay(url, map, out, dataset, root, args);
    assert!(
        r.status.success(),
        "hrmap replay {args:?}: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}
