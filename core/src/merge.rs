//! The update (paper eqs. 2-3) by inverse mapping: every global pixel whose centre falls in the
//! local window is updated once per upload and channel from the local value it maps to.

use crate::grid::{floor_near, INV_RES};
use crate::{
    f64_int_bits, floor_div_res, ByteOp, MergeLut, PixelMasks, Pose2, Tile, TileKey, LOCAL_COLS,
    LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, LOCAL_ROWS, RES_M, TILE_PLANE, TILE_PX,
};

/// Distance from an integer below which the kernel's incremental quotient is not trusted: its
/// error against the exact expression stays below 1e-7 pixels up to 1e8 m from the origin.
const NEAR_KERNEL: f64 = 1e-5;
const ROWS_F: f64 = LOCAL_ROWS as f64;
const COLS_F: f64 = LOCAL_COLS as f64;
/// Position in the padded mask table of a cell outside the window (a zero mask).
const OUTSIDE: u32 = PixelMasks::PAD_COLS as u32 - 1;
const OUTSIDE_F: f64 = OUTSIDE as f64;
const STRIDE_F: f64 = PixelMasks::STRIDE as f64;
/// Position of local cell (0, 0) in the padded mask table.
const ORIGIN_F: f64 = (PixelMasks::PAD_ROWS * PixelMasks::STRIDE + PixelMasks::PAD_COLS) as f64;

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

/// Below this `|cos|` or `|sin|`, a side of the window is treated as not bounding a row's
/// columns (the run then spans the footprint; the kernels test every pixel exactly anyway).
const DEGENERATE: f64 = 1e-6;
/// Far beyond any tile, in pixels: the bound of a side that does not bound the row.
const UNBOUNDED_PX: f64 = 1e9;

/// `max` without NaN handling (the operands are finite).
#[inline(always)]
fn max_f64(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// `min` without NaN handling (the operands are finite).
#[inline(always)]
fn min_f64(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// One side of the window (`lo < a*dx + coef*dy <= hi`) as column bounds of the tile's rows,
/// in pixels from the tile's first column, linear in the row: `start + step * (j - j_lo)`.
#[derive(Clone, Copy)]
struct SideBounds {
    lo_start: f64,
    hi_start: f64,
    step: f64,
}

impl SideBounds {
    #[allow(clippy::too_many_arguments)]
    fn new(a: f64, coef: f64, lo: f64, hi: f64, dy0: f64, tx_px: f64) -> Self {
        if a.abs() < DEGENERATE {
            return Self {
                lo_start: -UNBOUNDED_PX,
                hi_start: UNBOUNDED_PX,
                step: 0.0,
            };
        }
        let inv_a = 1.0 / a;
        let b0 = coef * dy0;
        let (u, v) = ((lo - b0) * inv_a, (hi - b0) * inv_a);
        let (u, v) = if a > 0.0 { (u, v) } else { (v, u) };
        Self {
            lo_start: u * INV_RES + tx_px,
            hi_start: v * INV_RES + tx_px,
            step: -coef * inv_a,
        }
    }
}

/// The geometry of one upload over one tile that every kernel shares: the tile pixels of the
/// footprint, the window's sides as constraints on a row, and DESIGN.md's exact expression.
pub(crate) struct TileWindow {
    /// Inclusive global pixel bounds of the footprint inside the tile.
    pub i_lo: i64,
    pub i_hi: i64,
    pub j_lo: i64,
    pub j_hi: i64,
    /// `cos(yaw)`, `sin(yaw)`.
    pub c: f64,
    pub s: f64,
    tx_m: f64,
    ty_m: f64,
    /// The tile's first column.
    ti0: i64,
    side_x: SideBounds,
    side_y: SideBounds,
}

impl TileWindow {
    /// `None` when the footprint misses the tile.
    #[inline(always)]
    pub fn new(key: TileKey, pose: &Pose2) -> Option<Self> {
        let (fi0, fi1, fj0, fj1) = footprint_pixels(pose);
        let (ti0, tj0) = (key.i0(), key.j0());
        let i_lo = fi0.max(ti0);
        let i_hi = fi1.min(ti0 + TILE_PX - 1);
        let j_lo = fj0.max(tj0);
        let j_hi = fj1.min(tj0 + TILE_PX - 1);
        if i_lo > i_hi || j_lo > j_hi {
            return None;
        }
        let (c, s) = pose.cos_sin();
        let dy0 = (j_lo as f64 + 0.5) * RES_M - pose.y_m;
        // The ego's x in pixels from the tile's first column.
        let tx_px = pose.x_m * INV_RES - ti0 as f64;
        Some(Self {
            i_lo,
            i_hi,
            j_lo,
            j_hi,
            c,
            s,
            tx_m: pose.x_m,
            ty_m: pose.y_m,
            ti0,
            // p_x = c*dx + s*dy in (-30, 30], p_y = -s*dx + c*dy in (-15, 15].
            side_x: SideBounds::new(c, s, -LOCAL_HALF_LENGTH_M, LOCAL_HALF_LENGTH_M, dy0, tx_px),
            side_y: SideBounds::new(-s, c, -LOCAL_HALF_WIDTH_M, LOCAL_HALF_WIDTH_M, dy0, tx_px),
        })
    }

    /// The map offset `dy` of row `j`'s centres from the ego, and the inclusive columns
    /// `[ia, ib]` of the row that may lie in the window (a superset, within the footprint);
    /// `None` when none does.
    ///
    /// A pixel is inside only if its centre (column + 0.5, in pixels) lies between the two
    /// sides' bounds; rounding the bounds and widening them by 2 pixels keeps every such pixel
    /// (the bounds' float error is below 0.1 pixel).
    #[inline(always)]
    pub fn row_run(&self, j: i64) -> Option<(f64, i64, i64)> {
        let n = (j - self.j_lo) as f64;
        let (x, y) = (&self.side_x, &self.side_y);
        let lo = max_f64(x.lo_start + x.step * n, y.lo_start + y.step * n);
        let hi = min_f64(x.hi_start + x.step * n, y.hi_start + y.step * n);
        if lo > hi {
            return None;
        }
        let (i_lo, i_hi) = (self.i_lo - self.ti0, self.i_hi - self.ti0);
        let ia = i_lo.max(f64_int_bits(max_f64(lo, -4.0)) - 2);
        let ib = i_hi.min(f64_int_bits(min_f64(hi, 260.0)) + 2);
        (ia <= ib).then(|| (self.row_dy(j), ia + self.ti0, ib + self.ti0))
    }

    /// The map offset `dy` of row `j`'s centres from the ego.
    #[inline(always)]
    pub fn row_dy(&self, j: i64) -> f64 {
        (j as f64 + 0.5) * RES_M - self.ty_m
    }

    /// `(q_r, q_c)` at column `i` of row `j`, in pixels: `q_r = (30 - p_x) / 0.3` and
    /// `q_c = (15 - p_y) / 0.3`; along a row, `q_r` steps by `-c` and `q_c` by `+s` per
    /// column. Computed this way they differ from DESIGN.md's expression by less than 1e-7
    /// pixels up to 1e8 m from the origin; kernels re-check exactly near an integer.
    #[inline(always)]
    pub fn q_at(&self, i: i64, j: i64) -> (f64, f64) {
        let u = (i as f64 + 0.5) - self.tx_m * INV_RES;
        let dyq = (j as f64 + 0.5) - self.ty_m * INV_RES;
        (
            ROWS_F / 2.0 - self.s * dyq - self.c * u,
            COLS_F / 2.0 - self.c * dyq + self.s * u,
        )
    }

    /// DESIGN.md's expression for column `i` of the row at `dy`: the position in the padded
    /// mask table ([`PixelMasks::index`]) of the local cell holding the pixel's centre, or
    /// `None` outside the window.
    #[inline(always)]
    pub fn exact_local(&self, i: i64, dy: f64) -> Option<usize> {
        let dx = (i as f64 + 0.5) * RES_M - self.tx_m;
        let r = floor_div_res(LOCAL_HALF_LENGTH_M - (self.c * dx + self.s * dy));
        let cc = floor_div_res(LOCAL_HALF_WIDTH_M - (-self.s * dx + self.c * dy));
        ((0..LOCAL_ROWS as i64).contains(&r) && (0..LOCAL_COLS as i64).contains(&cc))
            .then(|| PixelMasks::index(r as isize, cc as isize))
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

/// The portable kernel (f64 per pixel; vectorized by the compiler).
#[inline(always)]
#[allow(clippy::manual_range_contains)] // `&`/`|` on comparisons keep the loop branch-free
pub(crate) fn merge_into_tile_impl(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> usize {
    let Some(win) = TileWindow::new(key, pose) else {
        return 0;
    };
    let (ti0, tj0) = (key.i0(), key.j0());
    let (c, s) = (win.c, win.s);
    // A fixed-size array, so the clamped gather below needs no bounds check.
    let masks = masks.padded();
    let [unseen, seen] = lut.ops;
    let data = tile.as_mut_bytes();
    // Position in the padded mask table per column of the current row (OUTSIDE outside), and
    // the masks gathered for them; a row of a tile is at most 256 pixels.
    let mut local_idx = [OUTSIDE; TILE_PX as usize];
    let (mut mask_a, mut mask_b) = ([0u8; TILE_PX as usize], [0u8; TILE_PX as usize]);
    let (mut cur, mut prev) = (&mut mask_a, &mut mask_b);
    // The row whose masks are gathered but whose rule is not applied yet: (base, len).
    let mut pending: Option<(usize, usize)> = None;
    let mut updated = 0usize;
    for j in win.j_lo..=win.j_hi {
        let Some((dy, ia, ib)) = win.row_run(j) else {
            continue;
        };
        let run = &mut local_idx[(ia - win.i_lo) as usize..=(ib - win.i_lo) as usize];
        let (qr0, qc0) = win.q_at(ia, j);
        let mut near = false;
        let mut inside_count = 0usize;
        for (n, slot) in run.iter_mut().enumerate() {
            let nf = n as f64;
            let (r, nr) = floor_near(qr0 - c * nf, NEAR_KERNEL);
            let (cc, nc) = floor_near(qc0 + s * nf, NEAR_KERNEL);
            near |= nr | nc;
            let inside = (r >= 0.0) & (r < ROWS_F) & (cc >= 0.0) & (cc < COLS_F);
            inside_count += usize::from(inside);
            let idx = if inside {
                ORIGIN_F + r * STRIDE_F + cc
            } else {
                OUTSIDE_F
            };
            *slot = f64_int_bits(idx) as u32;
        }
        if near {
            inside_count = 0;
            for (n, slot) in run.iter_mut().enumerate() {
                let local = win.exact_local(ia + n as i64, dy);
                inside_count += usize::from(local.is_some());
                *slot = local.map_or(OUTSIDE, |l| l as u32);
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
            *m = masks[(idx as usize).min(PixelMasks::LEN - 1)];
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
