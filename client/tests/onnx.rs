//! HRMapNet through ONNX Runtime from Rust: the committed tiny model against the outputs
//! Python's ONNX Runtime gave for the same inputs (`model/testdata`, written by
//! `python -m hrmapnet.testdata`), a model that breaks the contract, and CUDA asked for on a
//! machine without it. Needs `ORT_DYLIB_PATH` (`scripts/test` sets it from `scripts/ort-lib`);
//! without it the tests say so and skip.

use std::path::PathBuf;

use hrmap_client::onnx::{CameraFrame, Execution, OnnxOptions, OnnxPerception, ORT_DYLIB_ENV};
use hrmap_client::ClientError;

fn model_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../model")
}

/// These tests need ONNX Runtime's library; without it they fail saying how to get it
/// (`scripts/test` sets it), never pass without running.
fn require_runtime() {
    assert!(
        std::env::var_os(ORT_DYLIB_ENV).is_some(),
        "{ORT_DYLIB_ENV} is not set: export ORT_DYLIB_PATH=$(scripts/ort-lib)"
    );
}

/// Whether this machine has an NVIDIA GPU (its device node).
fn cuda_device_present() -> bool {
    std::path::Path::new("/dev/nvidia0").exists()
}

/// A reference array (`model/testdata/tiny-io/NAME.npy`, written by NumPy): shape and elements.
fn load<T: npyz::Deserialize>(name: &str) -> (Vec<u64>, Vec<T>) {
    let path = model_dir()
        .join("testdata/tiny-io")
        .join(format!("{name}.npy"));
    let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file)).unwrap();
    let shape = npy.shape().to_vec();
    (shape, npy.into_vec().unwrap())
}

fn load_f32(name: &str) -> Vec<f32> {
    load::<f32>(name).1
}

/// Runs the model on the reference inputs `model/testdata/tiny-io` holds: `(scores, points)`.
fn run_reference(model: &mut OnnxPerception) -> (Vec<f32>, Vec<f32>) {
    let frame = CameraFrame::new(2, 64, 128, load_f32("images"), load_f32("ego2img")).unwrap();
    let mask: Vec<bool> = load::<bool>("prior_mask").1;
    let (scores, points) = model
        .run_raw(
            &frame,
            &load_f32("local_map"),
            &load::<i64>("prior_pos").1,
            &load_f32("prior_label"),
            &mask,
        )
        .unwrap();
    (scores.to_vec(), points.to_vec())
}

#[test]
fn the_tiny_model_matches_python_onnx_runtime() {
    require_runtime();
    let mut model = OnnxPerception::load(
        &model_dir().join("hrmapnet-tiny.onnx"),
        OnnxOptions::default(),
    )
    .unwrap();
    let spec = model.spec();
    assert_eq!(
        (spec.num_cams, spec.image_h, spec.image_w, spec.prior_cells),
        (2, 64, 128, 5000)
    );
    assert_eq!(model.provider(), "CPU");
    let (scores, points) = run_reference(&mut model);
    let (scores_shape, want_scores) = load::<f32>("scores");
    let (points_shape, want_points) = load::<f32>("points");
    assert_eq!(scores_shape, [1, 10, 3]);
    assert_eq!(points_shape, [1, 10, 20, 2]);
    let max_diff = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    let ds = max_diff(&scores, &want_scores);
    let dp = max_diff(&points, &want_points);
    assert!(ds <= 1e-5 && dp <= 1e-5, "scores {ds}, points {dp}");
}

#[test]
fn the_default_rig_is_the_model_s_synthetic_rig() {
    // model/'s `camera_rig` wrote the reference ego2img; `infer` without images uses ours.
    let want = load_f32("ego2img");
    let got = hrmap_client::onnx::default_rig(2, 64, 128);
    assert_eq!(got.len(), want.len());
    for (i, (a, b)) in got.iter().zip(&want).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * b.abs().max(1.0),
            "element {i}: {a} vs {b}"
        );
    }
}

#[test]
fn a_model_that_breaks_the_contract_is_rejected_with_every_problem() {
    require_runtime();
    let path = model_dir().join("testdata/bad-contract.onnx");
    let err = match OnnxPerception::load(&path, OnnxOptions::default()) {
        Err(e) => e,
        Ok(_) => panic!("the bad model loaded"),
    };
    let ClientError::Contract { problems, .. } = &err else {
        panic!("not a contract error: {err}");
    };
    let text = err.to_string();
    for want in [
        "missing input 'prior_mask'",
        "unexpected input 'extra'",
        "input 'prior_pos': element type Int32, expected Int64",
        "input 'local_map': dimension 2 is 100, expected 200",
        "input 'ego2img': dimension 1 (N_cam) is 3, elsewhere 2",
        "output 'points': dimension 1 (Q) is 3, elsewhere 5000",
    ] {
        assert!(text.contains(want), "'{want}' missing from:\n{text}");
    }
    assert!(problems.len() >= 6, "{problems:?}");
    // inspect reports the same without failing
    let report = OnnxPerception::inspect(&path).unwrap();
    assert_eq!(&report.problems, problems);
    assert_eq!(report.inputs.len(), 6);
}

#[test]
fn cuda_asked_for_without_a_gpu_falls_back_to_cpu_with_the_reason() {
    require_runtime();
    assert!(
        !cuda_device_present(),
        "this machine has a GPU: the fallback cannot be shown here; \
         cuda_runs_on_the_gpu (run with --ignored) is the test for it"
    );
    let options = OnnxOptions {
        execution: Execution::Cuda { device_id: 0 },
        ..OnnxOptions::default()
    };
    let model = OnnxPerception::load(&model_dir().join("hrmapnet-tiny.onnx"), options).unwrap();
    assert_eq!(model.provider(), "CPU");
    let reason = model.fallback_reason().expect("a reason");
    assert!(
        reason.starts_with("CUDA execution provider unavailable, running on CPU: "),
        "{reason}"
    );
    #[cfg(feature = "cuda")]
    assert!(reason.contains("built without CUDA"), "{reason}");
    #[cfg(not(feature = "cuda"))]
    assert!(reason.contains("without its `cuda` feature"), "{reason}");
}

#[test]
#[ignore = "needs an NVIDIA GPU, --features cuda and ORT_DYLIB_PATH at the onnxruntime-gpu \
            library with CUDA and cuDNN on LD_LIBRARY_PATH (scripts/gpu-check runs it)"]
fn cuda_runs_on_the_gpu() {
    require_runtime();
    assert!(cuda_device_present(), "no NVIDIA GPU (/dev/nvidia0)");
    let cuda = OnnxOptions {
        execution: Execution::Cuda { device_id: 0 },
        ..OnnxOptions::default()
    };
    let mut gpu = OnnxPerception::load(&model_dir().join("hrmapnet-tiny.onnx"), cuda).unwrap();
    assert_eq!(
        gpu.provider(),
        "CUDA",
        "fell back: {:?}",
        gpu.fallback_reason()
    );
    // The reference inputs on the GPU give Python ONNX Runtime's outputs (GPU tolerance).
    let (scores, points) = run_reference(&mut gpu);
    let close = |got: &[f32], want: &[f32]| {
        assert_eq!(got.len(), want.len());
        assert!(!got.is_empty());
        got.iter().zip(want).all(|(a, b)| (a - b).abs() <= 1e-3)
    };
    assert!(close(&scores, &load_f32("scores")), "scores differ");
    assert!(close(&points, &load_f32("points")), "points differ");
}

#[test]
fn bad_options_and_files_are_clear_errors() {
    require_runtime();
    let bad = OnnxOptions {
        score_threshold: f32::NAN,
        ..OnnxOptions::default()
    };
    let tiny = model_dir().join("hrmapnet-tiny.onnx");
    assert!(OnnxPerception::load(&tiny, bad)
        .unwrap_err()
        .to_string()
        .contains("score threshold"));
    let err =
        OnnxPerception::load(&model_dir().join("nope.onnx"), OnnxOptions::default()).unwrap_err();
    assert!(err.to_string().contains("nope.onnx"), "{err}");
    let not_a_model = model_dir().join("README.md");
    let err = OnnxPerception::load(&not_a_model, OnnxOptions::default()).unwrap_err();
    assert!(
        matches!(&err, ClientError::ModelLoad { path, .. } if path.ends_with("README.md")),
        "{err}"
    );
    assert!(err.to_string().contains("cannot load the model"), "{err}");
    assert!(CameraFrame::new(2, 64, 128, vec![0.0; 10], vec![0.0; 32]).is_err());
}
