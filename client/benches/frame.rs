//! The client's per-frame overhead, excluding the model and the network (one thread):
//! (1) both priors for one frame from a warm tile cache, (2) rasterizing 50 elements of 20
//! points (the official implementation's 50 queries x 20 points), (3) encoding an upload
//! (bit-packing + zstd), (4) all of a frame's own work: priors, rasterize, encode, queue.
//!
//! Run: `cargo bench -p hrmap-client --bench frame` (on divan; its flags follow `--`).

mod common;

use std::hint::black_box;
use std::sync::LazyLock;

use divan::counter::ItemsCount;
use divan::Bencher;
use hrmap_client::cache::TileCache;

use hrmap_client::upload::{EncodedUpload, UploadQueue, UploadQueueConfig};
use hrmap_client::MapConnection;
use hrmap_core::{
    ElementClass, LocalRaster, MapElement, Policy, Pose2, Priors, Rasterizer, TileMap,
    DEFAULT_HALF_WIDTH_M, QUERY_CELLS,
};

/// xorshift64*, so runs are repeatable.
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A drive along a gently curving road: pose `n` of `count`.
fn route_pose(n: usize) -> Pose2 {
    let s = n as f64 * 2.0;
    Pose2::new(
        s,
        40.0 * (s / 300.0).sin(),
        (40.0 / 300.0 * (s / 300.0).cos()).atan(),
    )
    .unwrap()
}

/// 50 elements of 20 points in the ego frame: 20 dividers and 20 boundaries (gently curved
/// lines across the window) and 10 ped crossings (quadrilaterals of 20 points).
fn elements(rng: &mut Rng) -> Vec<MapElement> {
    let mut out = Vec::with_capacity(50);
    for i in 0..40 {
        let class = if i < 20 {
            ElementClass::Divider
        } else {
            ElementClass::Boundary
        };
        let y0 = rng.next_f64() * 30.0 - 15.0;
        let bend = rng.next_f64() * 4.0 - 2.0;
        let points = (0..20)
            .map(|p| {
                let t = p as f64 / 19.0;
                [
                    -30.0 + 60.0 * t,
                    y0 + bend * (t * std::f64::consts::PI).sin(),
                ]
            })
            .collect();
        out.push(MapElement::new(class, points));
    }
    for _ in 0..10 {
        let (x0, y0) = (rng.next_f64() * 50.0 - 25.0, rng.next_f64() * 20.0 - 10.0);
        let corners = [
            [x0, y0],
            [x0 + 4.0, y0],
            [x0 + 4.0, y0 + 8.0],
            [x0, y0 + 8.0],
        ];
        let points = (0..20)
            .map(|p| {
                let (e, t) = (p / 5, (p % 5) as f64 / 5.0);
                let (a, b) = (corners[e], corners[(e + 1) % 4]);
                [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
            })
            .collect();
        out.push(MapElement::new(ElementClass::PedCrossing, points));
    }
    out
}

/// The route's poses, and a cache warmed along it from a map built of 600 uploads of
/// rasterized elements (the replies come from that map): built once, shared by the benches.
static ROUTE: LazyLock<(Vec<Pose2>, TileCache)> = LazyLock::new(|| {
    let mut rng = Rng(0x5eed);
    let policy = Policy::paper();
    let mut map = TileMap::new(policy);
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M).unwrap();
    let mut raster = LocalRaster::zeros();
    let poses: Vec<Pose2> = (0..600).map(route_pose).collect();
    for (n, pose) in poses.iter().enumerate() {
        rasterizer
            .rasterize_into(&elements(&mut rng), &mut raster)
            .unwrap();
        map.apply_upload(pose, &raster.pixel_masks(), n as u64 + 1);
    }
    let cache = common::warm_cache(&map, policy, &poses);
    (poses, cache)
});

/// 64 frames' predicted elements.
fn frames() -> Vec<Vec<MapElement>> {
    let mut rng = Rng(0xf4a3);
    (0..64).map(|_| elements(&mut rng)).collect()
}

fn main() {
    let (poses, cache) = &*ROUTE;
    let mut priors = Priors::new(QUERY_CELLS).unwrap();
    cache
        .priors_into("bench", &poses[300], &mut priors)
        .unwrap();
    println!(
        "warm cache: {} tiles; a frame's query prior holds {} cells",
        cache.stats().tiles,
        priors.query.kept()
    );
    divan::main();
}

#[divan::bench]
fn priors_warm_cache(bencher: Bencher) {
    let (poses, cache) = &*ROUTE;
    let mut priors = Priors::new(QUERY_CELLS).unwrap();
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        cache
            .priors_into("bench", &poses[(n * 7) % poses.len()], &mut priors)
            .unwrap();
        black_box(&priors);
    });
}

#[divan::bench]
fn rasterize_50_elements_x_20_points(bencher: Bencher) {
    let frames = frames();
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M).unwrap();
    let mut raster = LocalRaster::zeros();
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        rasterizer
            .rasterize_into(&frames[n % frames.len()], &mut raster)
            .unwrap();
        black_box(&raster);
    });
}

#[divan::bench]
fn encode_upload_pack_and_zstd(bencher: Bencher) {
    let (poses, _) = &*ROUTE;
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M).unwrap();
    let rasters: Vec<LocalRaster> = frames()
        .iter()
        .map(|f| {
            let mut r = LocalRaster::zeros();
            rasterizer.rasterize_into(f, &mut r).unwrap();
            r
        })
        .collect();
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        let i = n % rasters.len();
        black_box(EncodedUpload::encode(
            "bench",
            "car",
            "car-1",
            0,
            poses[i],
            &rasters[i],
            true,
        ))
    });
}

/// The whole frame's own work. The queue's sender never runs on this thread (nothing polls
/// the runtime), so this measures the enqueue itself; the bounded queue drops the oldest as it
/// fills.
#[divan::bench]
fn frame_overhead_priors_rasterize_encode_queue(bencher: Bencher) {
    let (poses, cache) = &*ROUTE;
    let frames = frames();
    let mut priors = Priors::new(QUERY_CELLS).unwrap();
    let mut rasterizer = Rasterizer::new(DEFAULT_HALF_WIDTH_M).unwrap();
    let mut raster = LocalRaster::zeros();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let _guard = rt.enter();
    let queue = UploadQueue::spawn(
        MapConnection::builder("http://127.0.0.1:1").lazy().unwrap(),
        UploadQueueConfig::default(),
    )
    .unwrap();
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        let pose = poses[(n * 7) % poses.len()];
        cache.priors_into("bench", &pose, &mut priors).unwrap();
        rasterizer
            .rasterize_into(&frames[n % frames.len()], &mut raster)
            .unwrap();
        let id = format!("car-1-{n}");
        let up = EncodedUpload::encode("bench", "car", &id, 0, pose, &raster, true);
        black_box(queue.enqueue(up).unwrap());
    });
}
