//! A map in the official HRMapNet layout (a `torch.save` dict of per-city uint8 `[X, Y, 3]`
//! tensors, axis 0 along x, values in its 'prob' convention), converted by the model's
//! `python -m hrmapnet.convert_official`, imported with `hrmap map import`, and read back
//! with `hrmap region`: every HRMap pixel holds the official cell under its centre, as the
//! official retrieval picks it (computed here in f64, independently of the converter).
//! Needs model/'s Python environment: `HRMAP_MODEL_PYTHON` (scripts/test sets it).

use hrmap_e2e::{hrmap_ok, read_npy, ServerProcess};

#[test]
fn an_official_map_converts_and_imports_as_an_hrmapnet_map() {
    let python = std::env::var("HRMAP_MODEL_PYTHON").unwrap_or_else(|_| {
        panic!(
            "HRMAP_MODEL_PYTHON is not set: point it at model/'s Python \
             (HRMAP_MODEL_PYTHON=$(scripts/model-env)/bin/python; scripts/test sets it)"
        )
    });
    let dir = tempfile::tempdir().unwrap();
    let (nx, ny) = (260usize, 180usize);
    let (min_x, min_y) = (-21.47f64, 8.02f64);
    // The official map: sparse values in [2, 240] over 100, saved as the official code saves.
    let script = format!(
        "import numpy as np, torch\n\
         rng = np.random.default_rng(11)\n\
         d = np.full(({nx}, {ny}, 3), 100, np.uint8)\n\
         m = rng.random(d.shape) < 0.04\n\
         d[m] = rng.integers(2, 241, m.sum())\n\
         torch.save({{'PIT': torch.from_numpy(d)}}, r'{pt}')\n\
         np.save(r'{npy}', d)\n",
        pt = dir.path().join("official.pt").display(),
        npy = dir.path().join("official.npy").display(),
    );
    let model_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("model");
    let run = |args: &[&str]| {
        let out = std::process::Command::new(&python)
            .args(args)
            .current_dir(&model_dir)
            .output()
            .expect("run the model's Python");
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    run(&["-c", &script]);
    let file = dir.path().join("pit.hrmap");
    let said = run(&[
        "-m",
        "hrmapnet.convert_official",
        "--input",
        dir.path().join("official.pt").to_str().unwrap(),
        "--city",
        "PIT",
        "--out",
        file.to_str().unwrap(),
        "--min-x",
        &min_x.to_string(),
        "--min-y",
        &min_y.to_string(),
    ]);
    assert!(said.contains("tiles of PIT"), "{said}");

    let server = ServerProcess::start(&dir.path().join("s.db"), &[]);
    let url = server.url();
    let said = hrmap_ok(&[
        "map",
        "import",
        "--server",
        &url,
        "--file",
        file.to_str().unwrap(),
    ]);
    assert!(
        said.contains("imported map 'PIT' with policy hrmapnet"),
        "{said}"
    );

    // The region around the official bounds, one pixel of margin.
    let (i0, j0) = (
        (min_x / 0.3).floor() as i64 - 2,
        (min_y / 0.3).floor() as i64 - 2,
    );
    let (w, h) = (nx as u32 + 6, ny as u32 + 6);
    let region = dir.path().join("region.npy");
    hrmap_ok(&[
        "region",
        "--server",
        &url,
        "--map",
        "PIT",
        "--origin",
        &format!("{i0},{j0}"),
        "--size",
        &format!("{w},{h}"),
        "--out",
        region.to_str().unwrap(),
    ]);
    let (shape, got) = read_npy(&region);
    assert_eq!(shape, vec![3, h as usize, w as usize]);
    let (dshape, dense) = read_npy(&dir.path().join("official.npy"));
    assert_eq!(dshape, vec![nx, ny, 3]);
    let mut lit = 0;
    for k in 0..3 {
        for r in 0..h as usize {
            for c in 0..w as usize {
                let (i, j) = (i0 + c as i64, j0 + r as i64);
                let a = (((i as f64 + 0.5) * 0.3 - min_x) / 0.3).floor();
                let b = (((j as f64 + 0.5) * 0.3 - min_y) / 0.3).floor();
                let want = if a >= 0.0 && b >= 0.0 && (a as usize) < nx && (b as usize) < ny {
                    dense[(a as usize * ny + b as usize) * 3 + k]
                } else {
                    100
                };
                let v = got[(k * h as usize + r) * w as usize + c];
                assert_eq!(v, want, "pixel ({i}, {j}) channel {k}");
                lit += usize::from(want != 100);
            }
        }
    }
    assert!(lit > 1000, "{lit} official values checked");
}
