//! Core benchmarks (a bench binary, one thread): (1) the merge kernel in uploads per second,
//! 200x100x3 windows at random yaw; (2) unpacking an upload's bits into the kernel's masks;
//! (3) local-map retrieval from tiles in memory, µs per window; (4) a compact update of a 37 m
//! drive (370 noisy frames with two dividers and two boundaries, fused exactly): coding and
//! decoding its format 2 body, and its sizes.
//!
//! Run: `cargo bench -p hrmap-core --bench core`

use std::hint::black_box;
use std::time::{Duration, Instant};

use hrmap_core::{
    footprint_tiles, identity_op, CompactTile, CompactUpdate, FootprintPose, FusedTile,
    LocalRaster, PixelMasks, Policy, Pose2, TileKey, TileMap,
};

/// A small deterministic generator (xorshift64*), so runs are repeatable.
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn random_pose(rng: &mut Rng, side_m: f64) -> Pose2 {
    // A square around the origin, negative indices included.
    Pose2::new(
        (rng.next_f64() - 0.5) * side_m,
        (rng.next_f64() - 0.5) * side_m,
        rng.next_f64() * std::f64::consts::TAU - std::f64::consts::PI,
    )
    .expect("finite pose")
}

/// Runs `f` in rounds of about 0.25 s until `min_time` has passed and reports the median and
/// the best round (the best is the least disturbed by other load on a shared machine).
fn measure(name: &str, unit_per: &str, min_time: Duration, mut f: impl FnMut(u64)) {
    f(0);
    let start = Instant::now();
    let mut n = 0u64;
    let mut rounds: Vec<f64> = Vec::new();
    while start.elapsed() < min_time || rounds.len() < 3 {
        let round = Instant::now();
        let mut k = 0u64;
        while round.elapsed() < Duration::from_millis(250) {
            f(n);
            n += 1;
            k += 1;
        }
        rounds.push(round.elapsed().as_secs_f64() * 1e6 / k as f64);
    }
    rounds.sort_by(f64::total_cmp);
    let (best, median) = (rounds[0], rounds[rounds.len() / 2]);
    println!(
        "{name}: median {median:.1} µs/{unit_per} ({:.0} {unit_per}s/s), best {best:.1} µs \
         ({:.0} {unit_per}s/s), {} rounds",
        1e6 / median,
        1e6 / best,
        rounds.len()
    );
}

fn main() {
    let min_time = Duration::from_secs_f64(
        std::env::var("BENCH_SECS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3.0),
    );
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    // A tenth of the pixels set.
    let masks: Vec<PixelMasks> = (0..16)
        .map(|seed| hrmap_core::testing::pseudo_random_raster(seed, 100).pixel_masks())
        .collect();
    let side_m: f64 = std::env::var("BENCH_AREA_M")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(150.0);
    println!("poses uniform in a {side_m} m square");
    let poses: Vec<Pose2> = (0..4096).map(|_| random_pose(&mut rng, side_m)).collect();

    let mut map = TileMap::new(Policy::paper());
    // Pre-populate so the kernel, not tile allocation, is measured.
    for (n, pose) in poses.iter().enumerate() {
        map.apply_upload(pose, &masks[n % masks.len()], n as u64 + 1);
    }
    println!("map: {} tiles", map.len());
    measure("merge (paper, random yaw)", "upload", min_time, |n| {
        let i = n as usize;
        black_box(map.apply_upload(&poses[i % poses.len()], &masks[i % masks.len()], n));
    });
    let mut hmap = TileMap::new(Policy::hrmapnet());
    for (n, pose) in poses.iter().enumerate() {
        hmap.apply_upload(pose, &masks[n % masks.len()], n as u64 + 1);
    }
    measure("merge (hrmapnet, random yaw)", "upload", min_time, |n| {
        let i = n as usize;
        black_box(hmap.apply_upload(&poses[i % poses.len()], &masks[i % masks.len()], n));
    });
    let packed: Vec<Vec<u8>> = (0..16)
        .map(|_| {
            let mut raster = LocalRaster::zeros();
            for k in 0..3 {
                for r in 0..200 {
                    for c in 0..100 {
                        if rng.next_f64() < 0.1 {
                            raster.set(k, r, c, 1);
                        }
                    }
                }
            }
            raster.to_packed()
        })
        .collect();
    measure("unpack upload masks", "upload", min_time, |n| {
        black_box(PixelMasks::from_packed(&packed[n as usize % packed.len()]).unwrap());
    });
    let update = drive_update(&mut rng);
    let coded = hrmap_core::compress(&update.to_coded_body(), 19);
    println!(
        "compact update of a 37 m drive: {} tiles, format 2 {} B, format 1 {} B (zstd 19)",
        update.tiles.len(),
        coded.len(),
        update.encode_plain(19).len()
    );
    measure(
        "compact: code the format 2 body",
        "update",
        min_time,
        |_| {
            black_box(update.to_coded_body());
        },
    );
    measure(
        "compact: decode the format 2 payload",
        "update",
        min_time,
        |_| {
            black_box(CompactUpdate::decode(&coded).unwrap());
        },
    );
    let mut out = hrmap_core::LocalValues::filled(0);
    measure("retrieve local map", "window", min_time, |n| {
        let pose = &poses[n as usize % poses.len()];
        hrmap_core::retrieve_local_into(&map, pose, 0, &mut out);
        black_box(&out);
    });
}

/// The exact fusion of a 37 m drive at 10 Hz past two dividers and two boundaries, each
/// frame seeing each line a pixel left or right at random (perception noise), with its
/// footprint every 5 m.
fn drive_update(rng: &mut Rng) -> CompactUpdate {
    let policy = Policy::paper();
    let mut tiles: std::collections::BTreeMap<TileKey, FusedTile> = Default::default();
    let mut footprint = Vec::new();
    for n in 0..370 {
        let mut raster = LocalRaster::zeros();
        for (k, col) in [(0, 38), (0, 61), (2, 12), (2, 88)] {
            let col = col + (rng.next_f64() * 3.0) as usize - 1;
            for row in 0..200 {
                for c in col..col + 3 {
                    raster.set(k, row, c, 1);
                }
            }
        }
        let masks = raster.pixel_masks();
        let (yaw, d) = (0.3 + 0.0004 * n as f64, 0.1 * n as f64);
        let pose = Pose2::new(100.0 + d * yaw.cos(), 40.0 + d * yaw.sin(), yaw).unwrap();
        for key in footprint_tiles(&pose) {
            tiles
                .entry(key)
                .or_insert_with(|| FusedTile::new(&policy))
                .fuse_window(key, &pose, &masks, &policy);
        }
        if n % 50 == 0 || n == 369 {
            footprint.push(FootprintPose::quantize(&pose).unwrap());
        }
    }
    CompactUpdate {
        tiles: tiles
            .iter()
            .flat_map(|(k, f)| CompactTile::from_fused(*k, f, identity_op(&policy)))
            .collect(),
        footprint,
    }
}
