//! The dataset readers on real files in the datasets' own formats (tests/data): the
//! Argoverse 2 forecasting scenario (parquet) and the nuScenes fixture dataroot (v1.0 tables,
//! map expansion 1.3).

use std::path::PathBuf;

use hrmap_cli::datasets::av2_scenario::{Scenario, SCENARIO_STEP_NS};
use hrmap_cli::datasets::nuscenes::{NuScenes, NuScenesMap};
use hrmap_core::ElementClass;

fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data")
        .join(rel)
}

#[test]
fn the_scenario_has_58_tracks_and_a_fleet_of_six_led_by_the_av() {
    let s = Scenario::read(&data(
        "av2/forecasting/0a1e6f0a-1817-4a98-b02e-db8c9327d151",
    ))
    .unwrap();
    assert_eq!(s.tracks.len(), 58);
    let rows: usize = s.tracks.iter().map(|t| t.trajectory.poses.len()).sum();
    assert_eq!(rows, 2434);
    let fleet = s.fleet();
    let names: Vec<&str> = fleet.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        ["AV", "138902", "138951", "139390", "139400", "139544"]
    );
    let av = &fleet[0];
    assert_eq!(av.poses.len(), 110);
    // 10 Hz, in order; the first row of the AV as in the file's CSV twin.
    assert!(av
        .poses
        .windows(2)
        .all(|w| w[1].timestamp_ns - w[0].timestamp_ns == SCENARIO_STEP_NS));
    let p = av.poses[0].pose;
    assert!((p.x_m + 433.71031511630383).abs() < 1e-9 && (p.y_m - 1326.4229802368).abs() < 1e-9);
    assert!((p.yaw_rad - 1.5022921725578375).abs() < 1e-12);
    assert!((av.length_m() - 55.1).abs() < 0.1, "{}", av.length_m());
}

#[test]
fn a_file_that_is_not_parquet_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("scenario_x.parquet");
    std::fs::write(&f, b"not parquet").unwrap();
    let e = Scenario::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("scenario_x.parquet"), "{e}");
    let e = Scenario::read(&data("nuscenes")).unwrap_err().to_string();
    assert!(e.contains("no scenario_*.parquet"), "{e}");
}

#[test]
fn the_nuscenes_fixture_reads_as_eight_boston_scenes() {
    let ns = NuScenes::read(&data("nuscenes"), None).unwrap();
    assert_eq!(ns.version, "v1.0-trainval");
    assert_eq!(ns.scenes.len(), 8);
    assert!(ns.scenes.iter().all(|s| s.location == "boston-seaport"));
    let val = ns.select(Some("val"), None).unwrap();
    assert_eq!(val.len(), 6);
    assert_eq!(ns.select(Some("train"), None).unwrap().len(), 2);
    let s = &ns.select(None, Some(&["scene-0553".to_owned()])).unwrap()[0];
    // 20 s of LIDAR_TOP at 10 Hz (key frames and sweeps), microseconds made nanoseconds.
    let poses = &s.trajectory.poses;
    assert_eq!(poses.len(), 200);
    assert!(poses
        .windows(2)
        .all(|w| w[1].timestamp_ns - w[0].timestamp_ns == 100_000_000));
    // The scene's real position (nuScenes scene points) lies on its drive.
    let (x, y) = (1316.2, 1038.7);
    let nearest = poses
        .iter()
        .map(|p| (p.pose.x_m - x).hypot(p.pose.y_m - y))
        .fold(f64::INFINITY, f64::min);
    assert!(nearest < 1.0, "{nearest}");
}

#[test]
fn the_boston_expansion_gives_the_three_classes() {
    let map = NuScenesMap::read(&data("nuscenes"), "boston-seaport").unwrap();
    let count = |c| map.elements.iter().filter(|e| e.class == c).count();
    assert_eq!(count(ElementClass::Divider), 8);
    assert_eq!(count(ElementClass::PedCrossing), 8);
    let boundary_m: f64 = map
        .elements
        .iter()
        .filter(|e| e.class == ElementClass::Boundary)
        .flat_map(|e| e.points_map_m.windows(2))
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum();
    assert!(boundary_m > 1000.0, "{boundary_m} m of road boundary");
    let e = NuScenesMap::read(&data("nuscenes"), "singapore-onenorth")
        .unwrap_err()
        .to_string();
    assert!(e.contains("singapore-onenorth.json"), "{e}");
}
