//! The update (paper eqs. 2-3) by inverse mapping: every global pixel whose centre falls in the
//! local window is updated once per upload and channel from the local value it maps to.

use crate::grid::{floor_near, INV_RES};
use crate::{
    f64_int_bits, fast_floor, floor_div_res, ByteOp, MergeLut, PixelMasks, Pose2, Tile, TileKey,
    LOCAL_COLS, LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, LOCAL_ROWS, RES_M, TILE_PLANE, TILE_PX,
};

/// Distance from an integer below which the kernel's incremental quotient is not trusted: its
/// error against the exact expression stays below 1e-7 pixels up to 1e8 m from the origin.
const NEAR_KERNEL: f64 = 1e-5;
const ROWS_F: f64 = LOCAL_ROWS as f64;
const COLS_F: f64 = LOCAL_COLS as f64;
/// Local index marking a tile pixel outside the window.
const OUTSIDE: u32 = PixelMasks::OUTSIDE as u32;
const OUTSIDE_F: f64 = OUTSIDE as f64;

/// Inclusive global pixel bounds `(i_min, i_max, j_min, j_max)` of the window's footprint,
/// widened by one pixel so every pixel whose centre is inside lies within.
fn footprint_pixels(pose: &Pose2) -> (i64, i64, i64, i64) {
    let corners = pose.window_corners_m();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in corners {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    (
        floor_div_res(x0) - 1,
        floor_div_res(x1) + 1,
        floor_div_res(y0) - 1,
        floor_div_res(y1) + 1,
    )
}

/// The tiles an upload at `pose` may update (a superset: a tile whose pixels all miss the
/// window is left unchanged by [`merge_into_tile`]).
pub fn footprint_tiles(pose: &Pose2) -> Vec<TileKey> {
    let (i0, i1, j0, j1) = footprint_pixels(pose);
    let mut out = Vec::with_capacity(4);
    for ty in (j0 >> 8)..=(j1 >> 8) {
        for tx in (i0 >> 8)..=(i1 >> 8) {
            out.push(TileKey::new(tx as i32, ty as i32));
        }
    }
    out
}

/// One side of the window as a constraint on a row: `lo < a*dx + b <= hi`.
#[derive(Clone, Copy)]
struct Side {
    a: f64,
    inv_a: f64,
    lo: f64,
    hi: f64,
}

impl Side {
    fn new(a: f64, lo: f64, hi: f64) -> Self {
        Self {
            a,
            inv_a: 1.0 / a,
            lo,
            hi,
        }
    }

    /// The range of `dx` (map offset from the ego along x, metres) where the constraint may
    /// hold for this `b`, widened by a pixel (a bound, not the exact test); `None` when it holds
    /// for no `dx`.
    #[inline(always)]
    fn dx_range(&self, b: f64) -> Option<(f64, f64)> {
        const SLACK_M: f64 = RES_M;
        if self.a.abs() < 1e-12 {
            return (b > self.lo - 1e-9 && b <= self.hi + 1e-9).then_some((f64::MIN, f64::MAX));
        }
        let (u, v) = ((self.lo - b) * self.inv_a, (self.hi - b) * self.inv_a);
        Some((u.min(v) - SLACK_M, u.max(v) + SLACK_M))
    }
}

/// Merges one upload into one tile; returns how many pixels of the tile it updated (0 when the
/// window misses the tile).
///
/// For global pixel centre `g`, `p = R(yaw)^T (g - t)`, `r = floor((30 - p_x) / 0.3)`,
/// `c = floor((15 - p_y) / 0.3)`; the pixel is updated iff `r` in `[0, 200)` and `c` in
/// `[0, 100)`, to `lut.ops[m].apply(v)` where `m` is the local bit of each channel (the byte
/// operations; `lut.table` is only their reference).
pub fn merge_into_tile(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if let Some(n) = crate::simd::merge_into_tile_x86(tile, key, pose, masks, lut) {
        return n;
    }
    merge_into_tile_impl(tile, key, pose, masks, lut)
}

/// The kernel; inlined into the dispatcher's per-CPU-feature copies.
#[inline(always)]
#[allow(clippy::manual_range_contains)] // `&`/`|` on comparisons keep the loop branch-free
pub(crate) fn merge_into_tile_impl(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> usize {
    let (fi0, fi1, fj0, fj1) = footprint_pixels(pose);
    let (ti0, tj0) = (key.i0(), key.j0());
    let i_lo = fi0.max(ti0);
    let i_hi = fi1.min(ti0 + TILE_PX - 1);
    let j_lo = fj0.max(tj0);
    let j_hi = fj1.min(tj0 + TILE_PX - 1);
    if i_lo > i_hi || j_lo > j_hi {
        return 0;
    }
    let (c, s) = pose.cos_sin();
    let (tx_m, ty_m) = (pose.x_m, pose.y_m);
    // As a fixed-size array, so the clamped gather below needs no bounds check.
    let masks: &[u8; PixelMasks::OUTSIDE + 1] = masks
        .as_slice()
        .try_into()
        .expect("PixelMasks holds one mask per local pixel and the sentinel");
    let [unseen, seen] = lut.ops;
    let data = tile.as_mut_bytes();
    // Local pixel index r * 100 + c per column of the current row (OUTSIDE outside), and the
    // masks gathered for them; a row of a tile is at most 256 pixels.
    let mut local_idx = [OUTSIDE; TILE_PX as usize];
    let (mut mask_a, mut mask_b) = ([0u8; TILE_PX as usize], [0u8; TILE_PX as usize]);
    let (mut cur, mut prev) = (&mut mask_a, &mut mask_b);
    // The row whose masks are gathered but whose rule is not applied yet: (base, len).
    let mut pending: Option<(usize, usize)> = None;
    let mut updated = 0usize;
    // p_x = c*dx + s*dy in (-30, 30], p_y = -s*dx + c*dy in (-15, 15].
    let side_x = Side::new(c, -LOCAL_HALF_LENGTH_M, LOCAL_HALF_LENGTH_M);
    let side_y = Side::new(-s, -LOCAL_HALF_WIDTH_M, LOCAL_HALF_WIDTH_M);
    for j in j_lo..=j_hi {
        let dy = (j as f64 + 0.5) * RES_M - ty_m;
        let (Some((ax, bx)), Some((ay, by))) = (side_x.dx_range(s * dy), side_y.dx_range(c * dy))
        else {
            continue;
        };
        let (dx_lo, dx_hi) = (ax.max(ay), bx.min(by));
        if dx_lo > dx_hi {
            continue;
        }
        let ia = i_lo.max(fast_floor((dx_lo + tx_m) * INV_RES) - 1);
        let ib = i_hi.min(fast_floor((dx_hi + tx_m) * INV_RES) + 1);
        if ia > ib {
            continue;
        }
        let run = &mut local_idx[(ia - i_lo) as usize..=(ib - i_lo) as usize];
        // In units of pixels: q_r = (30 - p_x) / 0.3 and q_c = (15 - p_y) / 0.3 are linear in
        // the column offset n. Computed this way they differ from DESIGN.md's expression by
        // far less than NEAR_KERNEL; near an integer the row is recomputed exactly below.
        let u = (ia as f64 + 0.5) - tx_m * INV_RES;
        let dyq = (j as f64 + 0.5) - ty_m * INV_RES;
        let qr0 = ROWS_F / 2.0 - s * dyq - c * u;
        let qc0 = COLS_F / 2.0 - c * dyq + s * u;
        let mut near = false;
        let mut inside_count = 0usize;
        for (n, slot) in run.iter_mut().enumerate() {
            let nf = n as f64;
            let (r, nr) = floor_near(qr0 - c * nf, NEAR_KERNEL);
            let (cc, nc) = floor_near(qc0 + s * nf, NEAR_KERNEL);
            near |= nr | nc;
            let inside = (r >= 0.0) & (r < ROWS_F) & (cc >= 0.0) & (cc < COLS_F);
            inside_count += usize::from(inside);
            let idx = if inside { r * COLS_F + cc } else { OUTSIDE_F };
            *slot = f64_int_bits(idx) as u32;
        }
        if near {
            inside_count = 0;
            for (n, slot) in run.iter_mut().enumerate() {
                let dx = ((ia + n as i64) as f64 + 0.5) * RES_M - tx_m;
                let r = floor_div_res(LOCAL_HALF_LENGTH_M - (c * dx + s * dy));
                let cc = floor_div_res(LOCAL_HALF_WIDTH_M - (-s * dx + c * dy));
                let inside =
                    (0..LOCAL_ROWS as i64).contains(&r) && (0..LOCAL_COLS as i64).contains(&cc);
                inside_count += usize::from(inside);
                *slot = if inside {
                    (r * LOCAL_COLS as i64 + cc) as u32
                } else {
                    OUTSIDE
                };
            }
        }
        if inside_count == 0 {
            continue;
        }
        let base = Tile::index(0, (ia - ti0) as usize, (j - tj0) as usize);
        let len = run.len();
        // Gather each pixel's mask (the sentinel, 0, outside the window) into this row's
        // buffer, then apply the rule to the previous row: reading masks stored a row earlier
        // avoids a store-to-load forwarding stall on the vector loads.
        for (m, &idx) in cur[..len].iter_mut().zip(run.iter()) {
            *m = masks[(idx as usize).min(PixelMasks::OUTSIDE)];
        }
        if let Some((b, l)) = pending.replace((base, len)) {
            apply_row(data, b, &prev[..l], seen, unseen);
        }
        std::mem::swap(&mut cur, &mut prev);
        updated += inside_count;
    }
    if let Some((b, l)) = pending {
        apply_row(data, b, &prev[..l], seen, unseen);
    }
    updated
}

/// The rule over one row of a tile, branch-free over contiguous bytes (vectorizes): `masks[n]`
/// is the gathered mask of pixel `base + n`. The three planes are updated in one pass, each
/// vector step loading all three before storing them: plane by plane, the loads of the next
/// plane (64 KiB further, the same offset modulo 4 KiB) waited on the stores just made to the
/// previous one (4K aliasing).
#[inline(always)]
fn apply_row(data: &mut [u8], base: usize, masks: &[u8], seen: ByteOp, unseen: ByteOp) {
    let n = masks.len();
    let (p0, rest) = data.split_at_mut(TILE_PLANE);
    let (p1, p2) = rest.split_at_mut(TILE_PLANE);
    let (r0, r1, r2) = (
        &mut p0[base..base + n],
        &mut p1[base..base + n],
        &mut p2[base..base + n],
    );
    let rule = |v: u8, m: u8, bit: u8| {
        let new = if m & bit != 0 {
            seen.apply(v)
        } else {
            unseen.apply(v)
        };
        if m & PixelMasks::INSIDE != 0 {
            new
        } else {
            v
        }
    };
    for (((a, b), c), &m) in r0
        .iter_mut()
        .zip(r1.iter_mut())
        .zip(r2.iter_mut())
        .zip(masks)
    {
        let (va, vb, vc) = (*a, *b, *c);
        *a = rule(va, m, 1);
        *b = rule(vb, m, 2);
        *c = rule(vc, m, 4);
    }
}

/// [`merge_into_tile`] without CPU-feature dispatch (for tests comparing the two).
#[doc(hidden)]
pub fn merge_into_tile_baseline(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> usize {
    merge_into_tile_impl(tile, key, pose, masks, lut)
}
