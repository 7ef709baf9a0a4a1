//! `hrmap compare-official` on the committed Argoverse 2 sensor logs: the `hrmapnet` policy
//! and the official HRMapNet update agree on most values and priors, and differ where the
//! official forward mapping leaves holes and collisions (rotated windows).

use hrmap_e2e::{hrmap, hrmap_ok, test_data};

#[test]
fn the_hrmapnet_policy_is_compared_with_the_official_update() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("official.json");
    let logs = test_data("av2/sensor");
    let printed = hrmap_ok(&[
        "compare-official",
        "--dataset",
        "av2",
        "--root",
        &logs,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(printed.contains("values equal"), "{printed}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let f = |k: &str| r[k].as_f64().unwrap();
    // Both logs at 10 Hz.
    assert!(f("uploads") > 300.0, "{r}");
    let equal = f("equal_fraction");
    assert!((0.9..1.0).contains(&equal), "{r}");
    assert!(
        f("holes_per_upload") > 0.0 && f("colliding_cells_per_upload") > 0.0,
        "{r}"
    );
    let classes = r["prior_iou"].as_array().unwrap();
    assert_eq!(classes.len(), 3, "{r}");
    for c in classes {
        let between = c["between_maps"].as_f64().unwrap();
        assert!((0.9..=1.0).contains(&between), "{c}");
        for k in ["hrmap_vs_gt", "official_vs_gt"] {
            assert!(c[k].as_f64().unwrap() > 0.7, "{c}");
        }
    }
    let bad = hrmap(&["compare-official", "--dataset", "kitti", "--root", "."]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("av2 or nuscenes"));
}
