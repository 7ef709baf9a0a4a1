//! The Argoverse 2 map reader on a real map archive (tests/data, CC BY-NC-SA 4.0).

use std::path::PathBuf;

use hrmap_cli::datasets::av2_map::Av2Map;
use hrmap_core::ElementClass;

fn log_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
}

#[test]
fn the_real_map_gives_dividers_crossings_and_an_outline() {
    let map = Av2Map::read(&log_dir()).unwrap();
    let count = |c| map.elements.iter().filter(|e| e.class == c).count();
    assert_eq!(count(ElementClass::PedCrossing), 11);
    assert_eq!(map.drivable.len(), 13);
    let dividers = count(ElementClass::Divider);
    assert!(dividers > 20, "{dividers} painted boundaries");
    assert!(count(ElementClass::Boundary) >= 1);
    // Every crossing is edge1 + edge2 reversed (2 + 2 points in this map).
    assert!(map
        .elements
        .iter()
        .filter(|e| e.class == ElementClass::PedCrossing)
        .all(|e| e.points_map_m.len() >= 4));
    // Outline points lie on drivable area edges (within the 0.1 m walk).
    let on_edge = |p: [f64; 2]| {
        map.drivable.iter().any(|poly| {
            (0..poly.len()).any(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy))
                    .clamp(0.0, 1.0);
                ((p[0] - a[0] - t * dx).powi(2) + (p[1] - a[1] - t * dy).powi(2)).sqrt() < 1e-6
            })
        })
    };
    for e in map
        .elements
        .iter()
        .filter(|e| e.class == ElementClass::Boundary)
    {
        assert!(e.points_map_m.iter().all(|&p| on_edge(p)));
    }
    // No painted boundary twice (in either direction).
    let mut keys: Vec<Vec<(i64, i64)>> = map
        .elements
        .iter()
        .filter(|e| e.class == ElementClass::Divider)
        .map(|e| {
            let mut k: Vec<(i64, i64)> = e
                .points_map_m
                .iter()
                .map(|p| ((p[0] * 100.0).round() as i64, (p[1] * 100.0).round() as i64))
                .collect();
            if k.first() > k.last() {
                k.reverse();
            }
            k
        })
        .collect();
    let n = keys.len();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), n);
}

#[test]
fn a_missing_or_broken_map_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = Av2Map::read(dir.path()).unwrap_err().to_string();
    assert!(err.contains("no log_map_archive_*.json"), "{err}");
    let f = dir.path().join("log_map_archive_x.json");
    std::fs::write(&f, "{\"lane_segments\": {}}").unwrap();
    let err = Av2Map::read(dir.path()).unwrap_err().to_string();
    assert!(err.contains("missing field"), "{err}");
}

#[test]
fn the_real_feather_poses_match_the_published_csv() {
    use hrmap_cli::datasets::av2_poses::read_poses_feather;
    let poses = read_poses_feather(&log_dir().join("city_SE3_egovehicle.feather")).unwrap();
    assert_eq!(poses.len(), 2706);
    // The first row of the log (also in the dataset's CSV conversion):
    // 315966253572412942, qw 0.97037575230605544, qz -0.2411613805338664, tx 5_172.668_216_028_519, ty 2_419.102_799_750_701
    let p = poses[0];
    assert_eq!(p.timestamp_ns, 315966253572412942);
    assert!(
        (p.pose.x_m - 5_172.668_216_028_519).abs() < 1e-9
            && (p.pose.y_m - 2_419.102_799_750_701).abs() < 1e-9
    );
    assert!(
        (p.pose.yaw_rad - (-0.4873)).abs() < 1e-3,
        "{}",
        p.pose.yaw_rad
    );
    let span_s = (poses[2705].timestamp_ns - poses[0].timestamp_ns) as f64 * 1e-9;
    assert!((span_s - 15.9).abs() < 0.1, "{span_s}");
    assert!(poses
        .windows(2)
        .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns));
}
