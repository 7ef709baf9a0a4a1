//! The command line's input decoders (`hrmap_cli::fuzzing`) on the stable toolchain: each
//! target over seeds made from the repository's real files (the nuScenes, Argoverse 2 and
//! model samples under `tests/data/` and `model/testdata/`), deterministic mutations of them,
//! and every input in `fuzz/regressions/<target>/`. `write_seed_corpus` (ignored) writes the
//! seeds to `fuzz/corpus/<target>/` for `scripts/fuzz`, which runs the same targets under
//! libFuzzer.

use std::path::{Path, PathBuf};

use hrmap_cli::formats::npy::{encode, Dtype};
use hrmap_cli::fuzzing::{TABLE_SEPARATOR, TARGETS};
use serde_json::Value;

#[path = "../../fuzz/tests/common/mutate.rs"]
mod mutate;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(rel: &str) -> Vec<u8> {
    let path = repo().join(rel);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn json(rel: &str) -> Vec<Value> {
    match serde_json::from_slice(&read(rel)).unwrap() {
        Value::Array(rows) => rows,
        other => panic!("{rel}: not a table: {other}"),
    }
}

const NUSCENES: &str = "tests/data/nuscenes/v1.0-trainval";
const AV2_LOG: &str = "tests/data/av2/sensor/adcf7d18-0510-35b0-a2fa-b4cea13a6d76";
const AV2_SCENARIO: &str = "tests/data/av2/forecasting/0a1e6f0a-1817-4a98-b02e-db8c9327d151";

/// The nuScenes sample's first scene with 40 sample data rows and what they refer to, as one
/// `dataset_nuscenes_tables` input (a valid one: it decodes to a scene).
fn nuscenes_tables_seed() -> Vec<u8> {
    let t = |name: &str| json(&format!("{NUSCENES}/{name}.json"));
    let token = |v: &Value, key: &str| v[key].as_str().unwrap().to_owned();
    let scene = t("scene")[0].clone();
    let samples: Vec<Value> = t("sample")
        .into_iter()
        .filter(|s| token(s, "scene_token") == token(&scene, "token"))
        .collect();
    let sample_tokens: Vec<String> = samples.iter().map(|s| token(s, "token")).collect();
    let data: Vec<Value> = t("sample_data")
        .into_iter()
        .filter(|d| sample_tokens.contains(&token(d, "sample_token")))
        .take(40)
        .collect();
    let pose_tokens: Vec<String> = data.iter().map(|d| token(d, "ego_pose_token")).collect();
    let poses: Vec<Value> = t("ego_pose")
        .into_iter()
        .filter(|p| pose_tokens.contains(&token(p, "token")))
        .collect();
    assert!(!samples.is_empty() && !data.is_empty() && !poses.is_empty());
    let tables = [
        Value::Array(vec![scene]),
        Value::Array(samples),
        Value::Array(data),
        Value::Array(poses),
        Value::Array(t("log")),
        Value::Array(t("calibrated_sensor")),
        Value::Array(t("sensor")),
    ];
    let mut out = Vec::new();
    for (i, table) in tables.iter().enumerate() {
        if i > 0 {
            out.push(TABLE_SEPARATOR);
        }
        out.extend(serde_json::to_vec(table).unwrap());
    }
    out
}

/// Valid inputs of each target, from real files.
fn seeds(target: &str) -> Vec<Vec<u8>> {
    match target {
        "cli_npy" => vec![
            encode(&[3, 4, 5], Dtype::U8, &[1; 60]),
            encode(&[2, 3], Dtype::F32, &[0; 24]),
            read("model/testdata/tiny-io/scores.npy"),
            read("model/testdata/tiny-io/points.npy"),
        ],
        "cli_poses_csv" => vec![
            b"x,y,yaw\n0,0,0\n1.5,-2,0.25\n".to_vec(),
            "\u{feff}yaw,x,y\r\n\"0.1\", 3 ,4\r\n\r\n"
                .as_bytes()
                .to_vec(),
        ],
        "cli_vectors_json" => vec![br#"{"elements": [
            {"class": "divider", "points": [[0, 0], [10, 1]]},
            {"class": "ped_crossing", "points": [[2, 2], [4, 2], [4, 4]]},
            {"class": "boundary", "points": [[-5, 3], [20, 3.5]], "score": 0.9}]}"#
            .to_vec()],
        "dataset_nuscenes_tables" => vec![nuscenes_tables_seed()],
        "dataset_nuscenes_map" => vec![read(
            "tests/data/nuscenes/maps/expansion/boston-seaport.json",
        )],
        "dataset_av2_map" => vec![read(&format!(
            "{AV2_SCENARIO}/log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"
        ))],
        "dataset_av2_poses" => vec![read(&format!("{AV2_LOG}/city_SE3_egovehicle.feather"))],
        "dataset_av2_scenario" => vec![read(&format!(
            "{AV2_SCENARIO}/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
        ))],
        other => panic!("no target {other}"),
    }
}

#[test]
fn every_input_decoder_survives_real_files_and_their_mutations() {
    assert_eq!(TARGETS.len(), 8);
    for (name, target) in TARGETS {
        let seeds = seeds(name);
        assert!(!seeds.is_empty(), "{name}");
        for seed in &seeds {
            target(seed);
            // Large files get fewer mutations: each decodes the whole file.
            let n = if seed.len() > 16 * 1024 { 150 } else { 2000 };
            for m in mutate::mutations(seed, n) {
                target(&m);
            }
        }
    }
}

#[test]
fn the_seeds_decode() {
    use hrmap_cli::datasets::nuscenes::{NuScenes, NuScenesTables};
    // The nuScenes seed is a valid input: the mutations start from something that decodes.
    let seed = nuscenes_tables_seed();
    let parts: Vec<String> = seed
        .split(|&b| b == TABLE_SEPARATOR)
        .map(|p| String::from_utf8(p.to_vec()).unwrap())
        .collect();
    assert_eq!(parts.len(), NuScenesTables::NAMES.len());
    let tables = NuScenesTables {
        scene: parts[0].clone(),
        sample: parts[1].clone(),
        sample_data: parts[2].clone(),
        ego_pose: parts[3].clone(),
        log: parts[4].clone(),
        calibrated_sensor: Some(parts[5].clone()),
        sensor: Some(parts[6].clone()),
    };
    let n = NuScenes::parse(Path::new("x"), "v1.0-x", &tables).unwrap();
    assert_eq!(n.scenes.len(), 1);
    assert!(!n.scenes[0].trajectory.poses.is_empty());
}

#[test]
fn regression_inputs_decode_without_panics() {
    for (name, target) in TARGETS {
        let dir = repo().join("fuzz/regressions").join(name);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries {
            let path = entry.unwrap().path();
            target(&std::fs::read(&path).unwrap());
        }
    }
}

#[test]
#[ignore = "writes the seed corpus for scripts/fuzz"]
fn write_seed_corpus() {
    for (name, _) in TARGETS {
        let dir = repo().join("fuzz/corpus").join(name);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, seed) in seeds(name).iter().enumerate() {
            std::fs::write(dir.join(format!("seed-{i}")), seed).unwrap();
        }
    }
}
