//! The fuzz targets of the command line's input decoders: every file a user hands `hrmap`
//! (`.npy` rasters, poses CSV, vectors JSON) and every dataset file a replay reads (nuScenes
//! tables and map expansions, Argoverse 2 map archives, ego-pose feather files and scenario
//! parquet files). Each function takes arbitrary bytes, decodes them as that file, and
//! panics only when the decoder breaks its contract: it must return an error or a value, and
//! a value must be well formed (shapes that match the data, finite coordinates).
//!
//! `fuzz/` runs them under libFuzzer (`scripts/fuzz`); `cli/tests/fuzz_inputs.rs` runs them on
//! stable over seeds from the repository's dataset samples, their mutations and every
//! regression input.

use std::path::{Path, PathBuf};

use crate::datasets::av2_map::Av2Map;
use crate::datasets::av2_poses::parse_poses_feather;
use crate::datasets::av2_scenario::Scenario;
use crate::datasets::nuscenes::{NuScenes, NuScenesMap, NuScenesTables};
use crate::formats::{npy, parse_poses, parse_vectors};

/// A fuzz target: decodes the bytes, panics on a broken contract.
pub type Target = fn(&[u8]);

/// Every target, by name (the names of `fuzz/`'s binaries).
pub const TARGETS: [(&str, Target); 8] = [
    ("cli_npy", npy_file),
    ("cli_poses_csv", poses_csv),
    ("cli_vectors_json", vectors_json),
    ("dataset_nuscenes_tables", nuscenes_tables),
    ("dataset_nuscenes_map", nuscenes_map),
    ("dataset_av2_map", av2_map),
    ("dataset_av2_poses", av2_poses),
    ("dataset_av2_scenario", av2_scenario),
];

/// For libFuzzer: a panic hook that aborts (libFuzzer's crash) on every panic except one
/// inside [`crate::datasets::guard::guarded`], which the readers turn into an error (a
/// third-party decoder failing on corrupt data, as users see it). Call once at start.
pub fn abort_on_unguarded_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !crate::datasets::guard::in_guard() {
            default(info);
            std::process::abort();
        }
    }));
}

/// The byte that separates the tables of a `dataset_nuscenes_tables` input (never in UTF-8).
pub const TABLE_SEPARATOR: u8 = 0xff;

fn finite(points: &[[f64; 2]]) -> bool {
    points.iter().flatten().all(|v| v.is_finite())
}

/// A `.npy` file: a decoded array's data is exactly its shape times its element size.
pub fn npy_file(data: &[u8]) {
    if let Ok(a) = npy::parse(Path::new("fuzz.npy"), data) {
        let expected = a
            .shape
            .iter()
            .try_fold(a.dtype.size(), |n, &d| n.checked_mul(d));
        assert_eq!(expected, Some(a.data.len()), "shape {:?}", a.shape);
    }
}

/// A poses CSV: decoded poses are finite.
pub fn poses_csv(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(poses) = parse_poses(Path::new("fuzz.csv"), &text) {
        for p in poses {
            assert!(p.x_m.is_finite() && p.y_m.is_finite() && p.yaw_rad.is_finite());
        }
    }
}

/// A vectors JSON: decoded elements have finite points.
pub fn vectors_json(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(elements) = parse_vectors(Path::new("fuzz.json"), &text) {
        for e in elements {
            assert!(finite(&e.points_ego_m));
        }
    }
}

/// The tables of a `dataset_nuscenes_tables` input: `scene`, `sample`, `sample_data`,
/// `ego_pose`, `log`, `calibrated_sensor`, `sensor` (the last two absent when empty),
/// separated by [`TABLE_SEPARATOR`]; missing parts are empty.
pub fn split_tables(data: &[u8]) -> NuScenesTables {
    let mut parts = data
        .split(|&b| b == TABLE_SEPARATOR)
        .map(|p| String::from_utf8_lossy(p).into_owned());
    let mut next = || parts.next().unwrap_or_default();
    NuScenesTables {
        scene: next(),
        sample: next(),
        sample_data: next(),
        ego_pose: next(),
        log: next(),
        calibrated_sensor: Some(next()).filter(|t| !t.is_empty()),
        sensor: Some(next()).filter(|t| !t.is_empty()),
    }
}

/// nuScenes tables ([`split_tables`]): decoded scenes have finite poses.
pub fn nuscenes_tables(data: &[u8]) {
    let tables = split_tables(data);
    if let Ok(n) = NuScenes::parse(Path::new("fuzz"), "v1.0-fuzz", &tables) {
        for scene in &n.scenes {
            for p in &scene.trajectory.poses {
                assert!(p.pose.x_m.is_finite() && p.pose.y_m.is_finite());
            }
        }
    }
}

/// A nuScenes map expansion: decoded elements have finite points.
pub fn nuscenes_map(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = NuScenesMap::parse(Path::new("fuzz.json"), "fuzz", &text) {
        for e in &m.elements {
            assert!(finite(&e.points_map_m));
        }
    }
}

/// An Argoverse 2 map archive: decoded elements and drivable areas are finite.
pub fn av2_map(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = Av2Map::parse(Path::new("fuzz.json"), &text) {
        for e in &m.elements {
            assert!(finite(&e.points_map_m));
        }
        for area in &m.drivable {
            assert!(finite(area));
        }
    }
}

/// An Argoverse 2 ego-pose feather file: decoded poses are finite and in time order.
pub fn av2_poses(data: &[u8]) {
    if let Ok(poses) = parse_poses_feather(Path::new("fuzz.feather"), data) {
        assert!(poses
            .windows(2)
            .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns));
        for p in poses {
            assert!(p.pose.x_m.is_finite() && p.pose.y_m.is_finite());
        }
    }
}

/// An Argoverse 2 scenario parquet file: every decoded track has poses in time order.
pub fn av2_scenario(data: &[u8]) {
    if let Ok(s) = Scenario::parse(PathBuf::from("fuzz.parquet"), data.to_vec()) {
        assert!(!s.tracks.is_empty());
        for t in &s.tracks {
            let poses = &t.trajectory.poses;
            assert!(poses
                .windows(2)
                .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns));
        }
        let _ = s.fleet();
    }
}
