//! The road-boundary ground truth of the replays (`geo`'s polygon union in
//! `hrmap_cli::datasets::outline`) against the training ground truth of `model/` (shapely's
//! `unary_union` in `hrmapnet.data.nuscenes.NuScenesMap`) on the same nuScenes map file:
//! the same rings, point for point within a millimetre.
//!
//! Needs model/'s Python environment: `HRMAP_MODEL_PYTHON` names its interpreter
//! (`scripts/test` sets it from `scripts/model-env`); without it the test fails and says so.

use std::path::{Path, PathBuf};
use std::process::Command;

use hrmap_cli::datasets::nuscenes::NuScenesMap;
use hrmap_core::ElementClass;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The rings of shapely's union of the map's road polygons, as the training code builds them.
fn shapely_rings(map_file: &Path) -> Vec<Vec<[f64; 2]>> {
    let python = std::env::var("HRMAP_MODEL_PYTHON").unwrap_or_else(|_| {
        panic!(
            "HRMAP_MODEL_PYTHON is not set: point it at model/'s Python \
             (HRMAP_MODEL_PYTHON=$(scripts/model-env)/bin/python; scripts/test sets it)"
        )
    });
    let script = r#"
import json, sys
from shapely.ops import unary_union
from hrmapnet.data.nuscenes import ExpansionMap
union = unary_union(ExpansionMap(sys.argv[1]).road)
rings = []
for poly in getattr(union, "geoms", [union]):
    for ring in [poly.exterior, *poly.interiors]:
        rings.append([list(c) for c in ring.coords])
print(json.dumps(rings))
"#;
    let out = Command::new(&python)
        .arg("-c")
        .arg(script)
        .arg(map_file)
        .current_dir(repo().join("model"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    assert!(
        out.status.success(),
        "shapely's union failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("rings as JSON")
}

/// The largest distance from a point of `from` (its vertices and points every 0.5 m along its
/// edges) to the nearest edge of `to`.
fn farthest(from: &[Vec<[f64; 2]>], to: &[Vec<[f64; 2]>]) -> f64 {
    let edges: Vec<([f64; 2], [f64; 2])> = to
        .iter()
        .flat_map(|r| r.windows(2).map(|w| (w[0], w[1])))
        .collect();
    let mut worst = 0.0f64;
    for w in from.iter().flat_map(|r| r.windows(2)) {
        let (a, b) = (w[0], w[1]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let steps = (len / 0.5).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            let d = edges
                .iter()
                .map(|&(c, e)| hrmap_core::testing::point_segment_distance(p, c, e))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
        }
    }
    worst
}

fn length(rings: &[Vec<[f64; 2]>]) -> f64 {
    rings
        .iter()
        .flat_map(|r| r.windows(2))
        .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
        .sum()
}

#[test]
fn road_boundaries_match_shapely_unary_union() {
    let dataroot = repo().join("tests/data/nuscenes");
    let map_file = dataroot.join("maps/expansion/boston-seaport.json");
    let ours: Vec<Vec<[f64; 2]>> = NuScenesMap::read(&dataroot, "boston-seaport")
        .unwrap()
        .elements
        .into_iter()
        .filter(|e| e.class == ElementClass::Boundary)
        .map(|e| e.points_map_m)
        .collect();
    let theirs = shapely_rings(&map_file);
    assert!(!ours.is_empty() && !theirs.is_empty());
    assert_eq!(ours.len(), theirs.len(), "rings");
    let (a, b) = (length(&ours), length(&theirs));
    assert!((a - b).abs() <= 1e-6 * b, "outline length {a} m vs {b} m");
    let (d1, d2) = (farthest(&ours, &theirs), farthest(&theirs, &ours));
    assert!(d1 <= 1e-3 && d2 <= 1e-3, "outlines {d1} m and {d2} m apart");
}
