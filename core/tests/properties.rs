//! Property tests of the core against DESIGN.md's formulas, written out independently here.

use hrmap_core::{
    FusedOp, LocalRaster, PixelMasks, Policy, PolicyKind, PolicyParams, Pose2, TileKey, TileMap,
    LOCAL_COLS, LOCAL_ROWS, RES_M,
};
use proptest::prelude::*;

/// The local cell `(r, c)` a map point falls in, or `None` outside the window (DESIGN.md,
/// "Update"), computed with plain floor and division.
fn local_cell_of(pose: &Pose2, gx: f64, gy: f64) -> Option<(usize, usize)> {
    let (c, s) = (pose.yaw_rad.cos(), pose.yaw_rad.sin());
    let (dx, dy) = (gx - pose.x_m, gy - pose.y_m);
    let px = c * dx + s * dy;
    let py = -s * dx + c * dy;
    let r = ((30.0 - px) / 0.3).floor();
    let col = ((15.0 - py) / 0.3).floor();
    ((0.0..200.0).contains(&r) && (0.0..100.0).contains(&col)).then_some((r as usize, col as usize))
}

/// The global pixel local `(r, c)` reads (DESIGN.md, "Retrieval").
fn global_pixel_of(pose: &Pose2, r: usize, col: usize) -> (i64, i64) {
    let (c, s) = (pose.yaw_rad.cos(), pose.yaw_rad.sin());
    let xr = 30.0 - (r as f64 + 0.5) * 0.3;
    let yc = 15.0 - (col as f64 + 0.5) * 0.3;
    let gx = (c * xr - s * yc) + pose.x_m;
    let gy = (s * xr + c * yc) + pose.y_m;
    ((gx / 0.3).floor() as i64, (gy / 0.3).floor() as i64)
}

/// The rule of DESIGN.md for one pixel, literally.
fn design_rule(kind: PolicyKind, p: &PolicyParams, v: u8, m: bool) -> u8 {
    let v = i32::from(v);
    let out = match kind {
        PolicyKind::Paper => {
            if m {
                (v + i32::from(p.s_plus)).min(i32::from(p.v_max))
            } else {
                (v - i32::from(p.s_minus)).max(i32::from(p.v_min))
            }
        }
        PolicyKind::Hrmapnet => {
            let n = i32::from(p.initial) + i32::from(p.s_plus) * i32::from(m);
            let v = v.max(n) - if m { 0 } else { i32::from(p.s_minus) };
            v.clamp(i32::from(p.v_min), i32::from(p.v_max))
        }
        // A vote without a voter on one class: its level (v / 42, at most 5) moves by one,
        // its slot (v % 42) stays (the rule's pixel-wide form: tests/fresh_rule.rs).
        PolicyKind::Fresh => {
            let level = (v / 42).min(5) + if m { 1 } else { -1 };
            level.clamp(0, 5) * 42 + v % 42
        }
    };
    out as u8
}

fn arb_pose() -> impl Strategy<Value = Pose2> {
    (-2000.0f64..2000.0, -2000.0f64..2000.0, -4.0f64..4.0)
        .prop_map(|(x, y, yaw)| Pose2::new(x, y, yaw).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Every global pixel an upload touches is exactly the set of pixels whose centre maps into
    /// the window, each updated from the local cell its centre maps to; retrieval reads, for each
    /// local cell, the pixel the retrieval formula names.
    #[test]
    fn upload_then_retrieve_is_consistent(pose in arb_pose(), seed in any::<u64>()) {
        let raster = hrmap_core::testing::pseudo_random_raster(seed, 100);
        let mut map = TileMap::new(Policy::paper());
        map.apply_upload(&pose, &raster.pixel_masks(), 1);
        let local = map.local_values(&pose);
        for r in (0..LOCAL_ROWS).step_by(7) {
            for c in (0..LOCAL_COLS).step_by(3) {
                let (i, j) = global_pixel_of(&pose, r, c);
                let centre = ((i as f64 + 0.5) * RES_M, (j as f64 + 0.5) * RES_M);
                for k in 0..3 {
                    let expected = match local_cell_of(&pose, centre.0, centre.1) {
                        Some((r2, c2)) => 30 * raster.get(k, r2, c2),
                        None => 0,
                    };
                    prop_assert_eq!(local.get(k, r, c), expected);
                    prop_assert_eq!(map.value(k, i, j), expected);
                }
            }
        }
    }

    /// With yaw a multiple of 90 degrees and the ego on a pixel corner, local and global grids
    /// coincide: retrieval after an upload gives the raster back exactly.
    #[test]
    fn aligned_round_trip_is_exact(a in -3000i64..3000, b in -3000i64..3000, quarter in 0u8..4, seed in any::<u64>()) {
        let yaw = f64::from(quarter) * std::f64::consts::FRAC_PI_2;
        let pose = Pose2::new(a as f64 * RES_M, b as f64 * RES_M, yaw).unwrap();
        let raster = hrmap_core::testing::pseudo_random_raster(seed, 300);
        let mut map = TileMap::new(Policy::paper());
        map.apply_upload(&pose, &raster.pixel_masks(), 1);
        let back = map.local_values(&pose).threshold(Policy::paper().params.s_th);
        prop_assert!(back == raster, "round trip differs");
    }

    /// Each policy's rule, over random sighting sequences, against DESIGN.md's formulas.
    #[test]
    fn policy_rules_match_design(
        hrmapnet in any::<bool>(),
        s_plus in 0u8..=255, s_minus in 0u8..=255,
        seq in proptest::collection::vec(any::<bool>(), 1..60),
    ) {
        let mut policy = if hrmapnet { Policy::hrmapnet() } else { Policy::paper() };
        policy.params.s_plus = s_plus;
        policy.params.s_minus = s_minus;
        let lut = policy.lut();
        let mut v = policy.params.initial;
        let mut reference = v;
        for m in seq {
            v = lut.table[usize::from(m)][usize::from(v)];
            reference = design_rule(policy.kind, &policy.params, reference, m);
            prop_assert_eq!(v, reference);
            prop_assert!(v >= policy.params.v_min && v <= policy.params.v_max);
        }
    }
}

proptest! {
    /// A run of updates fused into one operation gives, for every starting value, exactly the
    /// result of applying the policy's rule (DESIGN.md's formulas, written out here) update by
    /// update; any policy parameters, both rules, runs of any length.
    #[test]
    fn fused_updates_equal_updates_one_by_one(
        hrmapnet in any::<bool>(),
        initial in 0u8..=255, s_plus in 0u8..=255, s_minus in 0u8..=255,
        v_min in 0u8..=128, v_max in 128u8..=255,
        seq in proptest::collection::vec(any::<bool>(), 0..400),
    ) {
        let mut policy = if hrmapnet { Policy::hrmapnet() } else { Policy::paper() };
        policy.params = PolicyParams { initial: initial.clamp(v_min, v_max), s_plus, s_minus, s_th: 0, v_min, v_max };
        let fused = FusedOp::of_updates(&policy, seq.iter().copied());
        prop_assert!(fused.lo <= fused.hi);
        // Every value a map can hold: [v_min, v_max] (the initial value is in it and every
        // update keeps it there).
        for start in v_min..=v_max {
            let one_by_one = seq.iter().fold(start, |v, &m| design_rule(policy.kind, &policy.params, v, m));
            prop_assert_eq!(fused.apply(start), one_by_one, "start {}", start);
        }
    }

    /// Composition of any two clamps of shifts is one, and associative as a function.
    #[test]
    fn fused_operations_compose(
        ops in proptest::collection::vec((-256i16..=256, any::<u8>(), any::<u8>()), 1..6),
    ) {
        let ops: Vec<FusedOp> = ops
            .into_iter()
            .map(|(a, x, y)| FusedOp::new(a, x.min(y), x.max(y)).unwrap())
            .collect();
        let left = ops.iter().fold(FusedOp::IDENTITY, |f, g| f.then(*g));
        let right = ops.iter().rev().fold(FusedOp::IDENTITY, |g, f| f.then(g));
        for v in 0..=255u8 {
            let step = ops.iter().fold(v, |x, f| f.apply(x));
            prop_assert_eq!(left.apply(v), step);
            prop_assert_eq!(right.apply(v), step);
        }
    }
}

proptest! {
    /// The canonical form of an operation is the same function on its range, and two
    /// operations that agree there have the same canonical form.
    #[test]
    fn canonical_operations_are_the_same_function(
        a in (-256i16..=256, any::<u8>(), any::<u8>()),
        b in (-256i16..=256, any::<u8>(), any::<u8>()),
        v_min in 0u8..=128, v_max in 128u8..=255,
    ) {
        let op = |(add, x, y): (i16, u8, u8)| FusedOp::new(add, x.min(y), x.max(y)).unwrap();
        let (a, b) = (op(a), op(b));
        let (ca, cb) = (a.canonical(v_min, v_max), b.canonical(v_min, v_max));
        prop_assert!(FusedOp::new(ca.add, ca.lo, ca.hi).is_some());
        let same = (v_min..=v_max).all(|v| a.apply(v) == b.apply(v));
        for v in v_min..=v_max {
            prop_assert_eq!(ca.apply(v), a.apply(v), "v {}", v);
        }
        prop_assert_eq!(same, ca == cb);
    }
}

/// An upload centred on the origin straddles tiles (-1,-1), (0,-1), (-1,0), (0,0); every pixel of
/// all four is updated iff its centre lies in the window.
#[test]
fn upload_straddles_four_tiles_with_negative_indices() {
    let pose = Pose2::new(0.05, -0.1, 0.6).unwrap();
    let mut ones = LocalRaster::zeros();
    for k in 0..3 {
        for r in 0..LOCAL_ROWS {
            for c in 0..LOCAL_COLS {
                ones.set(k, r, c, 1);
            }
        }
    }
    let mut map = TileMap::new(Policy::paper());
    let mut changed = map.apply_upload(&pose, &ones.pixel_masks(), 7);
    changed.sort();
    assert_eq!(
        changed,
        vec![
            TileKey::new(-1, -1),
            TileKey::new(-1, 0),
            TileKey::new(0, -1),
            TileKey::new(0, 0)
        ]
    );
    assert!(changed.iter().all(|k| map.version(*k) == 7));
    let mut inside = 0;
    for j in -256..256 {
        for i in -256..256 {
            let centre = ((i as f64 + 0.5) * RES_M, (j as f64 + 0.5) * RES_M);
            let expected = if local_cell_of(&pose, centre.0, centre.1).is_some() {
                inside += 1;
                30
            } else {
                0
            };
            for k in 0..3 {
                assert_eq!(map.value(k, i, j), expected, "pixel ({i}, {j}) channel {k}");
            }
        }
    }
    // The window covers 1800 m^2 = 20,000 pixel areas.
    assert!((19_900..=20_100).contains(&inside), "{inside}");
    assert_eq!(map.value(0, -1, -1), 30);
}

fn repeat(map: &mut TileMap, pose: &Pose2, masks: &PixelMasks, n: u64, seq: &mut u64) {
    for _ in 0..n {
        *seq += 1;
        map.apply_upload(pose, masks, *seq);
    }
}

/// Values saturate at both ends and never wrap.
#[test]
fn saturation_at_both_ends() {
    let pose = Pose2::new(-500.0, 321.0, -2.0).unwrap();
    let mut ones = LocalRaster::zeros();
    ones.set(1, 100, 50, 1);
    let (ones, zeros) = (ones.pixel_masks(), LocalRaster::zeros().pixel_masks());
    let (i, j) = global_pixel_of(&pose, 100, 50);
    let mut seq = 0;

    let mut paper = TileMap::new(Policy::paper());
    repeat(&mut paper, &pose, &ones, 8, &mut seq);
    assert_eq!(paper.value(1, i, j), 240);
    repeat(&mut paper, &pose, &ones, 5, &mut seq);
    assert_eq!(paper.value(1, i, j), 255);
    repeat(&mut paper, &pose, &zeros, 254, &mut seq);
    assert_eq!(paper.value(1, i, j), 1);
    repeat(&mut paper, &pose, &zeros, 10, &mut seq);
    assert_eq!(paper.value(1, i, j), 0);

    // hrmapnet with its defaults: sightings hold 130, misses settle at 99.
    let mut h = TileMap::new(Policy::hrmapnet());
    repeat(&mut h, &pose, &ones, 20, &mut seq);
    assert_eq!(h.value(1, i, j), 130);
    repeat(&mut h, &pose, &zeros, 40, &mut seq);
    assert_eq!(h.value(1, i, j), 99);
    // ... and its clamps bind when the parameters reach them.
    let mut strong = Policy::hrmapnet();
    strong.params.s_plus = 200;
    strong.params.initial = 3;
    strong.params.s_minus = 50;
    let mut h = TileMap::new(strong);
    repeat(&mut h, &pose, &ones, 1, &mut seq);
    assert_eq!(h.value(1, i, j), 203);
    assert_eq!(
        h.value(0, i, j),
        2,
        "v = max(3, 3) - 50 clamps to v_min = 2"
    );
    let mut top = strong;
    top.params.initial = 100;
    let mut h = TileMap::new(top);
    repeat(&mut h, &pose, &ones, 1, &mut seq);
    assert_eq!(h.value(1, i, j), 240, "n = 300 clamps to v_max = 240");
}
