//! `hrmap eval` end to end on hand-computed cases (the real CLI, JSON files).

use serde_json::{json, Value};

use hrmap_e2e::{hrmap, hrmap_ok};

fn line(y: f64) -> Value {
    json!([[-10.0, y], [10.0, y]])
}

fn eval(dir: &std::path::Path, input: &Value) -> Value {
    let (i, o) = (dir.join("frames.json"), dir.join("report.json"));
    std::fs::write(&i, input.to_string()).unwrap();
    hrmap_ok(&[
        "eval",
        "--input",
        i.to_str().unwrap(),
        "--out",
        o.to_str().unwrap(),
    ]);
    serde_json::from_str(&std::fs::read_to_string(&o).unwrap()).unwrap()
}

#[test]
fn eval_on_hand_computed_cases() {
    let dir = tempfile::tempdir().unwrap();
    let classes = json!(["ped_crossing", "divider", "boundary"]);
    let fifty: Vec<[f64; 2]> = (0..50)
        .map(|i| [-10.0 + 20.0 * i as f64 / 49.0, 3.0])
        .collect();
    // Perfect predictions (the divider predicted as a 50-point copy of a 2-point GT line).
    let perfect = json!({
        "classes": classes,
        "thresholds_m": [0.5, 1.0, 1.5],
        "frames": [
            {"frame_id": "a", "gt": [{"class_id": 1, "points": line(3.0)}, {"class_id": 0, "points": [[0, 0], [4, 0], [4, 8], [0, 8], [0, 0]]}],
             "pred": [{"class_id": 1, "score": 0.9, "points": fifty}, {"class_id": 0, "score": 0.8, "points": [[0, 0], [4, 0], [4, 8], [0, 8], [0, 0]]}],
             "extra": "ignored"},
            {"frame_id": 7, "gt": [{"class_id": 2, "points": line(-6.0)}], "pred": [{"class_id": 2, "score": 0.5, "points": line(-6.0)}]}
        ]
    });
    let r = eval(dir.path(), &perfect);
    for class in ["ped_crossing", "divider", "boundary"] {
        for t in ["0.5", "1.0", "1.5"] {
            assert_eq!(r["ap"][class][t], json!(1.0), "{class} {t}: {r}");
        }
    }
    assert_eq!(r["mAP"], json!(1.0));
    assert_eq!(r["frames"], json!(2));

    // A duplicate and a prediction 0.8 m off: false positives at 0.5 m.
    let mixed = json!({
        "classes": classes,
        "frames": [{"gt": [{"class_id": 1, "points": line(0.0)}, {"class_id": 1, "points": line(5.0)}],
                    "pred": [{"class_id": 1, "score": 0.9, "points": line(0.1)},
                             {"class_id": 1, "score": 0.8, "points": line(0.0)},
                             {"class_id": 1, "score": 0.7, "points": line(5.8)}]}]
    });
    let r = eval(dir.path(), &mixed);
    let ap = |t: &str| r["ap"]["divider"][t].as_f64().unwrap();
    assert!((ap("0.5") - 0.5).abs() < 1e-12, "{r}");
    assert!((ap("1.0") - (0.5 + 0.5 * 2.0 / 3.0)).abs() < 1e-12, "{r}");
    assert_eq!(r["ap"]["ped_crossing"]["0.5"], json!(0.0), "no GT: AP 0");
    assert_eq!(r["num_gt"]["divider"], json!(2));
    assert_eq!(r["num_pred"]["divider"], json!(3));

    // Bad input: a clear error, no report.
    for (bad, want) in [
        (
            json!({"classes": classes, "frames": [{"gt": [{"class_id": 3, "points": line(0.0)}]}]}),
            "class_id 3",
        ),
        (
            json!({"classes": classes, "frames": [{"pred": [{"class_id": 0, "points": line(0.0)}]}]}),
            "missing field `score`",
        ),
        (
            json!({"classes": classes, "thresholds_m": [], "frames": []}),
            "at least one class and one threshold",
        ),
        (json!({"frames": []}), "missing field `classes`"),
    ] {
        let (i, o) = (
            dir.path().join("bad.json"),
            dir.path().join("bad-report.json"),
        );
        std::fs::write(&i, bad.to_string()).unwrap();
        let r = hrmap(&[
            "eval",
            "--input",
            i.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ]);
        assert!(!r.status.success());
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(stderr.contains(want), "{want}: {stderr}");
        assert!(!o.exists());
    }
}
