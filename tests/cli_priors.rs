//! `hrmap rasterize` and `hrmap prior` end to end: the real CLI, a real server process, the
//! files compared with rules written out here.

use hrmap_core::{Policy, Pose2, TileMap};
use hrmap_e2e::{hrmap, hrmap_ok, random_raster, read_npy, write_inputs, ServerProcess};

#[test]
fn rasterize_writes_the_raster_of_a_vectors_file() {
    let dir = tempfile::tempdir().unwrap();
    let vectors = dir.path().join("vectors.json");
    // A divider along the heading, a boundary entirely behind the window (clipped to
    // nothing), a crossing in front; extra keys everywhere.
    std::fs::write(
        &vectors,
        r#"{"frame_id": "abc", "elements": [
            {"class": "divider", "points": [[-40, 0], [40, 0]], "score": 0.93},
            {"class": "boundary", "points": [[-80, 5], [-60, 5]]},
            {"class": "ped_crossing", "points": [[10, -3], [14, -3], [14, 3], [10, 3]]}
        ]}"#,
    )
    .unwrap();
    let out = dir.path().join("raster.npy");
    let msg = hrmap_ok(&[
        "rasterize",
        "--vectors",
        vectors.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(msg.contains("3 elements"), "{msg}");
    let (shape, data) = read_npy(&out);
    assert_eq!(shape, vec![3, 200, 100]);
    let at = |k: usize, r: usize, c: usize| data[k * 20000 + r * 100 + c];
    for r in 0..200 {
        for c in 0..100 {
            assert_eq!(
                at(0, r, c),
                u8::from((48..=51).contains(&c)),
                "divider ({r}, {c})"
            );
            assert_eq!(at(2, r, c), 0, "boundary ({r}, {c})");
            // The crossing with its 0.45 m margin: x in [9.55, 14.45], |y| <= 3.45.
            let (x, y) = (30.0 - (r as f64 + 0.5) * 0.3, 15.0 - (c as f64 + 0.5) * 0.3);
            let dx = (10.0 - x).max(x - 14.0).max(0.0);
            let dy = (y.abs() - 3.0).max(0.0);
            let inside = (dx * dx + dy * dy).sqrt() <= 0.45 + 1e-9;
            assert_eq!(at(1, r, c), u8::from(inside), "crossing ({r}, {c})");
        }
    }

    // A wider stroke covers more.
    hrmap_ok(&[
        "rasterize",
        "--vectors",
        vectors.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--half-width",
        "1.05",
    ]);
    let (_, wide) = read_npy(&out);
    assert_eq!(wide[..100].iter().filter(|&&v| v == 1).count(), 8);
}

#[test]
fn rasterize_rejects_bad_input_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("raster.npy");
    let cases = [
        (
            r#"{"elements": [{"class": "divider", "points": [[1, 2]]}]}"#,
            &[][..],
            "element 0",
        ),
        (
            r#"{"elements": [{"class": "curb", "points": [[1, 2], [3, 4]]}]}"#,
            &[][..],
            "unknown class 'curb'",
        ),
        (
            r#"{"elements": [{"class": "divider", "points": [[1, "a"], [3, 4]]}]}"#,
            &[][..],
            "invalid type",
        ),
        (r#"{"elements": {}}"#, &[][..], "invalid type"),
        (
            r#"{"elements": []}"#,
            &["--half-width", "0"][..],
            "half width",
        ),
        (
            r#"{"elements": []}"#,
            &["--half-width", "-2"][..],
            "half width",
        ),
    ];
    for (i, (text, extra, want)) in cases.iter().enumerate() {
        let vectors = dir.path().join(format!("bad{i}.json"));
        std::fs::write(&vectors, text).unwrap();
        let mut args = vec![
            "rasterize",
            "--vectors",
            vectors.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = hrmap(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "case {i} succeeded");
        assert!(err.contains(want), "case {i}: {err}");
        assert!(!out.exists(), "case {i} wrote a file");
    }
    let o = hrmap(&[
        "rasterize",
        "--vectors",
        "/nonexistent.json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.json"));
    assert!(!out.exists());
}

#[test]
fn prior_writes_both_priors_of_the_map_the_server_holds() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    let url = server.url();
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "town", "--policy", "paper",
    ]);
    let poses: Vec<Pose2> = (0..6)
        .map(|n| Pose2::new(n as f64 * 7.5 - 20.0, 3.0 - n as f64, 0.4 * n as f64).unwrap())
        .collect();
    // Dense rasters (60% set), so the query prior has thousands of valid cells.
    let rasters: Vec<_> = (0..6).map(|s| random_raster(s + 40, 600)).collect();
    let (poses_csv, rasters_npy) = write_inputs(dir.path(), &poses, &rasters);
    let (pc, rn) = (poses_csv.to_str().unwrap(), rasters_npy.to_str().unwrap());
    hrmap_ok(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "town",
        "--poses",
        pc,
        "--rasters",
        rn,
    ]);
    let mut reference = TileMap::new(Policy::paper());
    for (n, (pose, raster)) in poses.iter().zip(&rasters).enumerate() {
        reference.apply_upload(pose, &raster.pixel_masks(), n as u64 + 1);
    }

    let out = dir.path().join("priors");
    let o = out.to_str().unwrap();
    hrmap_ok(&[
        "prior", "--server", &url, "--map", "town", "--poses", pc, "--out", o,
    ]);
    let (local_shape, local) = read_npy(&out.join("local.npy"));
    let (qm_shape, query_map) = read_npy(&out.join("query_map.npy"));
    let (qc_shape, cells) = read_npy(&out.join("query_cells.npy"));
    assert_eq!(local_shape, vec![6, 3, 200, 100]);
    assert_eq!(qm_shape, vec![6, 3, 100, 50]);
    assert_eq!(qc_shape, vec![6, 5000]);
    let cells: Vec<i64> = cells
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let mut max_valid = 0;
    for (q, pose) in poses.iter().enumerate() {
        let want = reference.local_values(pose);
        let l = &local[q * 60000..(q + 1) * 60000];
        for (i, (&got, &v)) in l.iter().zip(want.as_slice()).enumerate() {
            assert_eq!(got, u8::from(v > 24), "pose {q} local[{i}]");
        }
        // The 0.6 m map takes rows and columns 0, 2, 4, ...
        let m = &query_map[q * 15000..(q + 1) * 15000];
        let mut valid = Vec::new();
        for r in 0..100 {
            for c in 0..50 {
                let mut any = false;
                for k in 0..3 {
                    let v = l[k * 20000 + 2 * r * 100 + 2 * c];
                    assert_eq!(
                        m[k * 5000 + r * 50 + c],
                        v,
                        "pose {q} query_map[{k},{r},{c}]"
                    );
                    any |= v == 1;
                }
                if any {
                    valid.push((r * 50 + c) as i64);
                }
            }
        }
        let row = &cells[q * 5000..(q + 1) * 5000];
        assert_eq!(&row[..valid.len()], valid.as_slice(), "pose {q}");
        assert!(
            row[valid.len()..].iter().all(|&c| c == -1),
            "pose {q} padding"
        );
        max_valid = max_valid.max(valid.len());
    }
    assert!(
        max_valid > 1000,
        "the priors have content ({max_valid} cells)"
    );

    // A map that does not exist, a bad poses file: clear errors, nothing written.
    let o2 = dir.path().join("none");
    let r = hrmap(&[
        "prior",
        "--server",
        &url,
        "--map",
        "nope",
        "--poses",
        pc,
        "--out",
        o2.to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("nope"));
    assert!(!o2.exists());
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "x,y,yaw\n1,2,nan\n").unwrap();
    let r = hrmap(&[
        "prior",
        "--server",
        &url,
        "--map",
        "town",
        "--poses",
        bad.to_str().unwrap(),
        "--out",
        o2.to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    assert!(!o2.exists());
}
