//! Per-frame latency of HRMapNet (the committed tiny model) in ONNX Runtime on CPU, split
//! into building the priors from a warm cache, packing the inputs, inference and decoding.
//! Needs `ORT_DYLIB_PATH` (`export ORT_DYLIB_PATH=$(scripts/ort-lib)`).
//!
//! Run: `cargo bench -p hrmap-client --bench onnx` (`BENCH_FRAMES`, default 200;
//! `BENCH_MODEL` for another file, `BENCH_THREADS` for ONNX Runtime's intra-op threads).

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hrmap_client::onnx::{CameraFrame, OnnxOptions, OnnxPerception, ORT_DYLIB_ENV};
use hrmap_core::{rasterize, ElementClass, MapElement, Policy, Pose2, Priors, TileMap};

fn median(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

fn main() {
    if std::env::var_os(ORT_DYLIB_ENV).is_none() {
        println!("skipped: {ORT_DYLIB_ENV} is not set (export ORT_DYLIB_PATH=$(scripts/ort-lib))");
        return;
    }
    let frames: usize = std::env::var("BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let model_path = std::env::var("BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../model/hrmapnet-tiny.onnx")
        });
    let options = OnnxOptions {
        intra_threads: std::env::var("BENCH_THREADS")
            .ok()
            .and_then(|s| s.parse().ok()),
        ..OnnxOptions::default()
    };
    let mut model = OnnxPerception::load(&model_path, options).expect("load the model");
    let spec = model.spec();

    // A map along a straight road, uploaded from its own rasters; a cache warmed on it.
    let policy = Policy::paper();
    let mut map = TileMap::new(policy);
    let road = |pose: &Pose2| -> Vec<MapElement> {
        [
            (ElementClass::Divider, 0.0),
            (ElementClass::Boundary, 6.0),
            (ElementClass::Boundary, -6.0),
        ]
        .into_iter()
        .map(|(class, y)| {
            let a = pose.map_to_ego(pose.x_m - 40.0, y);
            let b = pose.map_to_ego(pose.x_m + 40.0, y);
            MapElement::new(class, vec![[a.0, a.1], [b.0, b.1]])
        })
        .collect()
    };
    let poses: Vec<Pose2> = (0..100)
        .map(|n| Pose2::new(n as f64 * 3.0, 0.5, 0.02).unwrap())
        .collect();
    for (n, pose) in poses.iter().enumerate() {
        let raster = rasterize(&road(pose), 0.45).unwrap();
        map.apply_upload(pose, &raster.pixel_masks(), n as u64 + 1);
    }
    let cache = common::warm_cache(&map, policy, &poses);

    let frame = CameraFrame::zeros(spec.num_cams, spec.image_h, spec.image_w);
    let mut priors = Priors::new(spec.prior_cells).unwrap();
    let (mut t_priors, mut t_pack, mut t_infer, mut t_decode, mut t_total) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..frames + 5 {
        let pose = poses[i % poses.len()];
        let start = Instant::now();
        cache.priors_into("bench", &pose, &mut priors).unwrap();
        let p = start.elapsed();
        model.predict(&frame, &priors).unwrap();
        let total = start.elapsed();
        if i >= 5 {
            let t = model.timings();
            t_priors.push(p);
            t_pack.push(t.pack);
            t_infer.push(t.inference);
            t_decode.push(t.decode);
            t_total.push(total);
        }
    }
    println!(
        "{} ({} cams {}x{}, K = {}), {frames} frames, ONNX Runtime CPU, median ms: priors {:.3}, \
         pack {:.3}, inference {:.2}, decode {:.3}, total {:.2}",
        model_path.file_name().unwrap().to_string_lossy(),
        spec.num_cams,
        spec.image_h,
        spec.image_w,
        spec.prior_cells,
        median(t_priors),
        median(t_pack),
        median(t_infer),
        median(t_decode),
        median(t_total)
    );
}
