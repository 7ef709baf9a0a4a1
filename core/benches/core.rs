//! Core benchmarks on divan (one thread): (1) the merge kernel, uploads per second, 200x100x3
//! windows at random yaw; (2) unpacking an upload's bits into the kernel's masks; (3) local-map
//! retrieval from tiles in memory, per window; (4) a compact update of a 37 m drive (370 noisy
//! frames with two dividers and two boundaries, fused exactly): coding and decoding its format
//! 2 body, and its sizes.
//!
//! Run: `cargo bench -p hrmap-core --bench core` (`BENCH_AREA_M=3000` spreads the poses over a
//! 3 km square instead of 150 m; divan's own flags follow `--`, e.g. `-- merge`).

use std::hint::black_box;

use divan::counter::ItemsCount;
use divan::Bencher;
use hrmap_core::testing::pseudo_random_raster;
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

/// The side of the square the poses are spread over, metres (`BENCH_AREA_M`, default 150).
fn side_m() -> f64 {
    std::env::var("BENCH_AREA_M")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(150.0)
}

/// 4,096 poses uniform in the square (negative indices included), any yaw.
fn poses() -> Vec<Pose2> {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let side = side_m();
    (0..4096)
        .map(|_| {
            Pose2::new(
                (rng.next_f64() - 0.5) * side,
                (rng.next_f64() - 0.5) * side,
                (rng.next_f64() - 0.5) * 2.0 * std::f64::consts::PI,
            )
            .expect("finite pose")
        })
        .collect()
}

/// 16 uploads' masks, a tenth of the pixels set.
fn masks() -> Vec<PixelMasks> {
    (0..16)
        .map(|seed| pseudo_random_raster(seed, 100).pixel_masks())
        .collect()
}

/// A map under `policy` with every pose's upload applied, so that the kernel, not tile
/// allocation, is measured.
fn populated(policy: Policy, poses: &[Pose2], masks: &[PixelMasks]) -> TileMap {
    let mut map = TileMap::new(policy);
    for (n, pose) in poses.iter().enumerate() {
        map.apply_upload(pose, &masks[n % masks.len()], n as u64 + 1);
    }
    map
}

fn main() {
    let (poses, masks) = (poses(), masks());
    println!(
        "poses uniform in a {} m square; map: {} tiles",
        side_m(),
        populated(Policy::paper(), &poses, &masks).len()
    );
    let update = drive_update();
    println!(
        "compact update of a 37 m drive: {} tiles, {} listed pixels; format 3 {} B, format 2 {} B, \
         format 1 {} B (zstd 19); cost {} units in format 3, {} in formats 1 and 2",
        update.tiles.len(),
        update.tiles.iter().map(|t| t.listed()).sum::<usize>(),
        update.encode(19).len(),
        hrmap_core::compress(&update.to_coded_body(), 19).len(),
        update.encode_plain(19).len(),
        CompactUpdate::cost(&update.encode(19)).unwrap().units,
        CompactUpdate::cost(&update.encode_plain(19)).unwrap().units
    );
    divan::main();
}

/// One upload after another into a populated map, throughput in uploads.
fn merge(bencher: Bencher, policy: Policy) {
    let (poses, masks) = (poses(), masks());
    let mut map = populated(policy, &poses, &masks);
    let mut n = 0u64;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        let i = n as usize;
        black_box(map.apply_upload(&poses[i % poses.len()], &masks[i % masks.len()], n))
    });
}

#[divan::bench]
fn merge_paper_random_yaw(bencher: Bencher) {
    merge(bencher, Policy::paper());
}

#[divan::bench]
fn merge_hrmapnet_random_yaw(bencher: Bencher) {
    merge(bencher, Policy::hrmapnet());
}

/// The drive's compact update applied to a map that holds it already, per update: under
/// `paper` (its exact fusion) and under `fresh` (the same drive fused, each operation reduced
/// to its vote, as vote fusion sends it), from another voter each time.
fn apply_drive(bencher: Bencher, policy: Policy) {
    let mut update = drive_update_for(policy);
    if policy == Policy::fresh() {
        for t in &mut update.tiles {
            for op in &mut t.palette {
                op.add = op.add.signum();
            }
        }
    }
    let mut map = TileMap::new(policy);
    let mut n = 0u64;
    let mut next = |n: u64| hrmap_core::Update::Compact {
        update: update.clone(),
        voter: hrmap_core::Voter::of("bench", n as i64 * 3_600_000_000_000),
    };
    map.apply_update(&next(0), 1);
    let updates: Vec<_> = (1..=16).map(&mut next).collect();
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        black_box(map.apply_update(&updates[n as usize % updates.len()], n + 1))
    });
}

#[divan::bench(sample_count = 20)]
fn apply_compact_drive_paper(bencher: Bencher) {
    apply_drive(bencher, Policy::paper());
}

#[divan::bench(sample_count = 20)]
fn apply_compact_drive_fresh(bencher: Bencher) {
    apply_drive(bencher, Policy::fresh());
}

/// The `fresh` rule's window votes (a scalar walk over the window's pixels, the three classes
/// and the voters of each pixel at once), each upload from another voter so every vote lands
/// (the measure includes copying the 20 KB of masks into the update).
#[divan::bench]
fn merge_fresh_random_yaw(bencher: Bencher) {
    let (poses, masks) = (poses(), masks());
    let mut map = populated(Policy::fresh(), &poses, &masks);
    let mut n = 0u64;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        let i = n as usize;
        let update = hrmap_core::Update::Window {
            pose: poses[i % poses.len()],
            masks: masks[i % masks.len()].clone(),
            voter: hrmap_core::Voter::of("bench", n as i64 * 3_600_000_000_000),
        };
        black_box(map.apply_update(&update, n))
    });
}

#[divan::bench]
fn unpack_upload_masks(bencher: Bencher) {
    let packed: Vec<Vec<u8>> = (0..16)
        .map(|seed| pseudo_random_raster(100 + seed, 100).to_packed())
        .collect();
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        black_box(PixelMasks::from_packed(&packed[n % packed.len()]).unwrap())
    });
}

#[divan::bench]
fn retrieve_local_map(bencher: Bencher) {
    let (poses, masks) = (poses(), masks());
    let map = populated(Policy::paper(), &poses, &masks);
    let mut out = hrmap_core::LocalValues::filled(0);
    let mut n = 0usize;
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        n += 1;
        hrmap_core::retrieve_local_into(&map, &poses[n % poses.len()], 0, &mut out);
        black_box(&out);
    });
}

#[divan::bench(sample_count = 10)]
fn compact_code_the_format_2_body(bencher: Bencher) {
    let update = drive_update();
    bencher.bench_local(|| black_box(update.to_coded_body()));
}

#[divan::bench(sample_count = 10)]
fn compact_decode_the_format_2_payload(bencher: Bencher) {
    let coded = hrmap_core::compress(&drive_update().to_coded_body(), 19);
    bencher.bench_local(|| black_box(CompactUpdate::decode(&coded).unwrap()));
}

#[divan::bench(sample_count = 10)]
fn compact_decode_the_format_3_payload(bencher: Bencher) {
    let listed = drive_update().encode(19);
    bencher.bench_local(|| black_box(CompactUpdate::decode(&listed).unwrap()));
}

/// The worst case of format 3 for the server: 16 tiles whose every pixel is listed (cost
/// about 2.75 million units), decoded; its time over its cost is what a cost unit takes.
#[divan::bench(sample_count = 3)]
fn compact_decode_format_3_every_pixel_listed(bencher: Bencher) {
    let mut rng = Rng(0x0bad_cafe);
    let tiles = (0..16)
        .map(|n| hrmap_core::CompactTile {
            key: TileKey::new(n, 0),
            palette: (0..8)
                .map(|a| hrmap_core::FusedOp::new(a, 0, 255).unwrap())
                .collect(),
            index: hrmap_core::TileIndex::Dense(
                (0..hrmap_core::TILE_BYTES)
                    .map(|_| 1 + (rng.next_f64() * 7.0) as u8)
                    .collect(),
            ),
        })
        .collect();
    let payload = CompactUpdate {
        tiles,
        footprint: Vec::new(),
    }
    .encode(3);
    println!(
        "every pixel listed: {} B, cost {} units",
        payload.len(),
        CompactUpdate::cost(&payload).unwrap().units
    );
    bencher.bench_local(|| black_box(CompactUpdate::decode(&payload).unwrap()));
}

/// The exact fusion of a 37 m drive at 10 Hz past two dividers and two boundaries, each
/// frame seeing each line a pixel left or right at random (perception noise), with its
/// footprint every 5 m.
fn drive_update() -> CompactUpdate {
    drive_update_for(Policy::paper())
}

/// [`drive_update`] fused under `policy`.
fn drive_update_for(policy: Policy) -> CompactUpdate {
    let mut rng = Rng(0x5eed_1234);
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
