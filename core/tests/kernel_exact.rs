//! The optimized merge kernel (every CPU-feature copy) against a naive implementation of
//! DESIGN.md's update, pixel for pixel, on poses chosen to sit on grid boundaries.

use hrmap_core::{
    footprint_tiles, merge_into_tile, merge_into_tile_baseline, LocalRaster, Policy, Pose2, Tile,
    TileKey, RES_M,
};

/// DESIGN.md's update, literally: for every pixel of the tile, map its centre into the window.
fn naive(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    raster: &LocalRaster,
    policy: &Policy,
) -> usize {
    let (c, s) = (pose.yaw_rad.cos(), pose.yaw_rad.sin());
    let mut n = 0;
    for jl in 0..256usize {
        for il in 0..256usize {
            let gx = ((key.i0() + il as i64) as f64 + 0.5) * RES_M;
            let gy = ((key.j0() + jl as i64) as f64 + 0.5) * RES_M;
            let (dx, dy) = (gx - pose.x_m, gy - pose.y_m);
            let (px, py) = (c * dx + s * dy, -s * dx + c * dy);
            let r = ((30.0 - px) / 0.3).floor();
            let col = ((15.0 - py) / 0.3).floor();
            if (0.0..200.0).contains(&r) && (0.0..100.0).contains(&col) {
                n += 1;
                for k in 0..3 {
                    let idx = Tile::index(k, il, jl);
                    let m = raster.get(k, r as usize, col as usize) == 1;
                    let v = tile.as_bytes()[idx];
                    tile.as_mut_bytes()[idx] = policy.update(v, m);
                }
            }
        }
    }
    n
}

fn poses() -> Vec<Pose2> {
    let mut out = Vec::new();
    let q = std::f64::consts::FRAC_PI_2;
    // On pixel corners, centres and edges, axis-aligned and not, near and far from the origin.
    for &(x, y) in &[
        (0.0, 0.0),
        (0.15, 0.15),
        (0.3, -0.3),
        (-0.45, 0.6),
        (12.0, -7.5),
        (3000.15, -2999.85),
        (123_456.3, -654_321.0),
        (4_000_000.05, 2_500_000.35),
        (-99_999_999.85, 99_999_999.95),
    ] {
        for yaw in [
            0.0,
            q,
            -q,
            2.0 * q,
            0.25 * q,
            0.5 * q,
            1.0e-9,
            -2.7,
            0.61,
            // Just either side of the threshold where a side stops bounding a row's columns.
            1.0e-6,
            q + 2.0e-6,
            -q - 5.0e-7,
        ] {
            out.push(Pose2::new(x, y, yaw).unwrap());
        }
    }
    out
}

/// Poses from a xorshift stream: positions up to 1e7 m from the origin (some snapped to a pixel
/// corner or centre), any yaw.
fn random_poses(n: usize) -> Vec<Pose2> {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|k| {
            let scale = [100.0, 1e4, 1e7][k % 3];
            let (mut px, mut py) = ((next() - 0.5) * scale, (next() - 0.5) * scale);
            if k % 4 == 1 {
                px = (px / RES_M).round() * RES_M;
                py = ((py / RES_M).floor() + 0.5) * RES_M;
            }
            let yaw = (next() - 0.5) * std::f64::consts::TAU;
            Pose2::new(px, py, yaw).unwrap()
        })
        .collect()
}

#[test]
fn optimized_kernel_equals_naive_update_everywhere() {
    check_against_naive(&poses());
}

#[test]
fn optimized_kernel_equals_naive_update_at_random_poses() {
    check_against_naive(&random_poses(120));
}

fn check_against_naive(poses: &[Pose2]) {
    assert!(!poses.is_empty());
    // A third of the pixels set.
    let raster = hrmap_core::testing::pseudo_random_raster(0x2545_F491_4F6C_DD1D, 333);
    let masks = raster.pixel_masks();
    for policy in [Policy::paper(), Policy::hrmapnet()] {
        let lut = policy.lut();
        for &pose in poses {
            for key in footprint_tiles(&pose) {
                // Start from a non-trivial tile so both ends of the rule are exercised.
                let start =
                    Tile::from_bytes((0..196_608u32).map(|i| (i * 37 % 256) as u8).collect())
                        .unwrap();
                let mut expected = start.clone();
                let n_naive = naive(&mut expected, key, &pose, &raster, &policy);
                let mut fast = start.clone();
                let n_fast = merge_into_tile(&mut fast, key, &pose, &masks, &lut);
                let mut base = start.clone();
                let n_base = merge_into_tile_baseline(&mut base, key, &pose, &masks, &lut);
                assert_eq!(
                    (n_fast, n_base),
                    (n_naive, n_naive),
                    "pixel count, pose {pose:?} tile {key}"
                );
                assert!(
                    fast == expected,
                    "dispatched kernel differs: pose {pose:?} tile {key}"
                );
                assert!(
                    base == expected,
                    "baseline kernel differs: pose {pose:?} tile {key}"
                );
            }
        }
    }
}
