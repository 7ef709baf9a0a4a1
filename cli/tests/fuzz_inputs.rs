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
        .take(12)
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

/// The forecasting sample's map archive cut to 4 lane segments, 2 crossings and 1 drivable
/// area (a valid archive of about 10 KB: libFuzzer mutates small inputs fast).
fn small_av2_map() -> Vec<u8> {
    let mut map: Value = serde_json::from_slice(&read(&format!(
        "{AV2_SCENARIO}/log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"
    )))
    .unwrap();
    for (key, keep) in [
        ("lane_segments", 4),
        ("pedestrian_crossings", 2),
        ("drivable_areas", 1),
    ] {
        let all = map[key].as_object().unwrap().clone();
        map[key] = Value::Object(all.into_iter().take(keep).collect());
    }
    serde_json::to_vec(&map).unwrap()
}

/// The nuScenes map expansion cut to 2 road segments, 2 crossings and 2 lane dividers with
/// the polygons, lines and nodes they use.
fn small_nuscenes_map() -> Vec<u8> {
    let map: Value = serde_json::from_slice(&read(
        "tests/data/nuscenes/maps/expansion/boston-seaport.json",
    ))
    .unwrap();
    let rows = |key: &str| map[key].as_array().cloned().unwrap_or_default();
    let text = |v: &Value, key: &str| v[key].as_str().unwrap_or_default().to_owned();
    let mut out = map.clone();
    let mut polygons = Vec::new();
    let mut lines = Vec::new();
    for key in [
        "road_segment",
        "ped_crossing",
        "lane_divider",
        "drivable_area",
    ] {
        let kept: Vec<Value> = rows(key).into_iter().take(2).collect();
        for r in &kept {
            polygons.push(text(r, "polygon_token"));
            lines.push(text(r, "line_token"));
        }
        out[key] = Value::Array(kept);
    }
    for key in ["road_divider", "lane"] {
        out[key] = Value::Array(Vec::new());
    }
    let polygon_rows: Vec<Value> = rows("polygon")
        .into_iter()
        .filter(|p| polygons.contains(&text(p, "token")))
        .collect();
    let line_rows: Vec<Value> = rows("line")
        .into_iter()
        .filter(|l| lines.contains(&text(l, "token")))
        .collect();
    let mut nodes: Vec<String> = Vec::new();
    let tokens = |v: &Value| -> Vec<String> {
        v.as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|t| t.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default()
    };
    for p in &polygon_rows {
        nodes.extend(tokens(&p["exterior_node_tokens"]));
        for h in p["holes"].as_array().into_iter().flatten() {
            nodes.extend(tokens(&h["node_tokens"]));
        }
    }
    for l in &line_rows {
        nodes.extend(tokens(&l["node_tokens"]));
    }
    out["polygon"] = Value::Array(polygon_rows);
    out["line"] = Value::Array(line_rows);
    out["node"] = Value::Array(
        rows("node")
            .into_iter()
            .filter(|n| nodes.contains(&text(n, "token")))
            .collect(),
    );
    serde_json::to_vec(&out).unwrap()
}

/// The first 20 poses of the AV2 sample log, written back as a feather file.
fn small_feather() -> Vec<u8> {
    let bytes = read(&format!("{AV2_LOG}/city_SE3_egovehicle.feather"));
    let mut reader =
        arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(bytes), None).unwrap();
    let batch = reader.next().unwrap().unwrap().slice(0, 20);
    let mut out = Vec::new();
    let mut writer = arrow_ipc::writer::FileWriter::try_new(&mut out, &batch.schema()).unwrap();
    writer.write(&batch).unwrap();
    writer.finish().unwrap();
    drop(writer);
    out
}

/// The first 60 rows of the forecasting scenario, written back as a parquet file.
fn small_parquet() -> Vec<u8> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let bytes = read(&format!(
        "{AV2_SCENARIO}/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
    ));
    let mut reader =
        ParquetRecordBatchReaderBuilder::try_new(hrmap_client::connection::Bytes::from(bytes))
            .unwrap()
            .build()
            .unwrap();
    let batch = reader.next().unwrap().unwrap().slice(0, 60);
    let mut out = Vec::new();
    let mut writer = parquet::arrow::ArrowWriter::try_new(&mut out, batch.schema(), None).unwrap();
    writer.write(&batch).unwrap();
    writer.close().unwrap();
    out
}

/// Valid inputs of each target: small ones made from the real files (the libFuzzer corpus),
/// then the real files themselves.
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
        "dataset_nuscenes_map" => vec![
            small_nuscenes_map(),
            read("tests/data/nuscenes/maps/expansion/boston-seaport.json"),
        ],
        "dataset_av2_map" => vec![
            small_av2_map(),
            read(&format!(
                "{AV2_SCENARIO}/log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"
            )),
        ],
        "dataset_av2_poses" => vec![
            small_feather(),
            read(&format!("{AV2_LOG}/city_SE3_egovehicle.feather")),
        ],
        "dataset_av2_scenario" => vec![
            small_parquet(),
            read(&format!(
                "{AV2_SCENARIO}/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
            )),
        ],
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
            for m in hrmap_core::testing::mutations(seed, n) {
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
    assert_eq!(
        seed.split(|&b| b == TABLE_SEPARATOR).count(),
        NuScenesTables::NAMES.len()
    );
    let tables = hrmap_cli::fuzzing::split_tables(&seed);
    assert!(tables.calibrated_sensor.is_some() && tables.sensor.is_some());
    let n = NuScenes::parse(Path::new("x"), "v1.0-x", &tables).unwrap();
    assert_eq!(n.scenes.len(), 1);
    assert!(!n.scenes[0].trajectory.poses.is_empty());

    // The small dataset seeds are valid files with content, and small.
    use hrmap_cli::datasets::{av2_map::Av2Map, av2_scenario::Scenario, nuscenes::NuScenesMap};
    let p = Path::new("x");
    let m = Av2Map::parse(p, std::str::from_utf8(&small_av2_map()).unwrap()).unwrap();
    assert!(!m.elements.is_empty());
    let text = String::from_utf8(small_nuscenes_map()).unwrap();
    assert!(!NuScenesMap::parse(p, "boston-seaport", &text)
        .unwrap()
        .elements
        .is_empty());
    let poses = hrmap_cli::datasets::av2_poses::parse_poses_feather(p, &small_feather()).unwrap();
    assert_eq!(poses.len(), 20);
    let s = Scenario::parse(p.into(), small_parquet()).unwrap();
    assert!(!s.tracks.is_empty());
    for seed in [
        small_av2_map(),
        small_nuscenes_map(),
        small_feather(),
        small_parquet(),
    ] {
        assert!(seed.len() < 32 * 1024, "{} bytes", seed.len());
    }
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
        // The small seeds only: each libFuzzer execution decodes its whole input.
        let small: Vec<Vec<u8>> = seeds(name)
            .into_iter()
            .filter(|s| s.len() <= 32 * 1024)
            .collect();
        assert!(!small.is_empty(), "{name}");
        for (i, seed) in small.iter().enumerate() {
            std::fs::write(dir.join(format!("seed-{i}")), seed).unwrap();
        }
    }
}
