//! The merge kernel in AVX2 intrinsics, bit-exact to the portable one in `merge.rs`.
//!
//! First every row of the tile is planned: its run of columns that may lie in the window and
//! the local coordinates `(q_r, q_c)` (pixels; linear in the row and the column) at the run's
//! start, in fixed point. Planning all rows before touching any lets their independent float
//! work overlap. Then per row, 8 columns at a time: the coordinates in i32 lanes with 23
//! fractional bits (one add per group), their floors by a shift, and each pixel's mask by one
//! byte load from a table whose zero border covers every lane (so no inside test). A group
//! where either coordinate lies within 2^-15 of an integer, where the fixed point's error
//! (below 1.6e-5 pixels) could change the floor, is recomputed with DESIGN.md's exact
//! expression. The rule is applied to whole 32-byte blocks of the previous row, each pixel's
//! operation looked up from its mask by one byte shuffle per parameter.

#![allow(unsafe_code)]

use std::arch::x86_64::*;
use std::mem::MaybeUninit;

use crate::f64_int_bits;
use crate::merge::TileWindow;
use crate::policy::ShuffleTables;
use crate::{MergeLut, PixelMasks, Pose2, Tile, TileKey, LOCAL_ROWS, TILE_PLANE};

/// Fractional bits of the fixed-point coordinates.
const FRAC_BITS: i32 = 23;
/// Fractional bits of the row plans' coordinates (i64), and the shift down to the lanes'.
const PLAN_BITS: i32 = 40;
const PLAN_SHIFT: i32 = PLAN_BITS - FRAC_BITS;
/// One pixel in the lanes' fixed point, and in the plans'.
const ONE_FIX: f64 = (1u32 << FRAC_BITS) as f64;
const ONE_PLAN: f64 = (1u64 << PLAN_BITS) as f64;
/// Mask of the fractional bits.
const FRAC_MASK: i32 = (1 << FRAC_BITS) - 1;
/// Half-width of the band around an integer where the fixed-point floor is not trusted:
/// 2^-15 pixels, more than the worst error of the lanes (2^-23 for truncating the plan, 2^-41
/// per row and column stepped in the plan, and 2^-24 per column for rounding the lanes' step,
/// over at most 255 columns: below 1.54e-5 pixels in all) plus the plan's own error against
/// DESIGN.md's expression (below 1e-7).
const NEAR_FIX: i32 = 1 << (FRAC_BITS - 15);
/// The lanes hold `q + pad + NEAR_FIX`: with the bias, "near an integer" is a fraction below
/// `2 * NEAR_FIX`, and away from one the floor of the biased value is that of `q + pad`.
const BIAS_PLAN: i64 = (NEAR_FIX as i64) << PLAN_SHIFT;
/// The range of `q_r + PAD_ROWS` and `q_c + PAD_COLS` (pixels) whose cells lie in the mask
/// table, less a margin for the fixed point's error; a row whose run reaches beyond (none
/// should: a run ends within 3 pixels of the window, and no lane leaves its run) takes the
/// exact path.
const R_RANGE: (f64, f64) = (0.5, (LOCAL_ROWS + 2 * PixelMasks::PAD_ROWS) as f64 - 0.5);
const C_RANGE: (f64, f64) = (0.5, PixelMasks::STRIDE as f64 - 0.5);
const PAD_ROWS_F: f64 = PixelMasks::PAD_ROWS as f64;
const PAD_COLS_F: f64 = PixelMasks::PAD_COLS as f64;
/// Columns per group and bytes per block of the rule.
const GROUP: usize = 8;
const BLOCK: usize = 32;
/// Columns of a tile row.
const ROW: usize = crate::TILE_PX as usize;

/// A row's masks by tile column (0 outside the window), aligned for 32-byte loads, and a tail
/// for the group of a short run near the row's end (its spare lanes store 0 past the run).
#[repr(C, align(32))]
struct RowMasks([u8; ROW + BLOCK]);

/// A row of the tile, planned: where its run lies and its coordinates at the run's start.
#[derive(Clone, Copy)]
struct RowPlan {
    /// The row in the tile.
    jl: usize,
    /// The run's first and last columns in the tile.
    na: usize,
    nb: usize,
    /// Blocks `[b_lo, b_hi)` of 32 columns that hold the run.
    b_lo: usize,
    b_hi: usize,
    /// `q_r` and `q_c` at the run's start, biased ([`BIAS_PLAN`], the table's border) in the
    /// lanes' fixed point; `None` when a group of the run would leave the mask table.
    q: Option<(i32, i32)>,
}

/// The per-mask shuffle tables of [`ShuffleTables`] in registers: `[channel][parameter]`.
type Shuffles = [[__m256i; 5]; 3];

/// The kernel. The caller guarantees the CPU supports AVX2 and POPCNT.
#[target_feature(enable = "avx2,popcnt")]
pub(crate) unsafe fn merge_into_tile_avx2(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> usize {
    let Some(win) = TileWindow::new(key, pose) else {
        return 0;
    };
    // Not initialized: `plan_rows` writes the rows it returns (a 256-row array would cost a
    // 14 KiB memset per call).
    let mut plans = [const { MaybeUninit::<RowPlan>::uninit() }; ROW];
    let n_rows = plan_rows(&win, key, &mut plans);
    // SAFETY: `plan_rows` initialized `plans[..n_rows]`.
    let plans = std::slice::from_raw_parts(plans.as_ptr() as *const RowPlan, n_rows);
    let shuffles = load_shuffles(&lut.shuffles);
    if lut.shuffles.add_sub_only {
        merge_rows::<true>(tile, key, &win, plans, masks, &shuffles)
    } else {
        merge_rows::<false>(tile, key, &win, plans, masks, &shuffles)
    }
}

/// Plans the tile's rows that the window may touch into `plans[..n]`; returns `n`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn plan_rows(
    win: &TileWindow,
    key: TileKey,
    plans: &mut [MaybeUninit<RowPlan>; ROW],
) -> usize {
    let (ti0, tj0) = (key.i0(), key.j0());
    // The coordinates at (first column, first row) of the tile, and their steps per column and
    // per row: q_r steps by -c per column and -s per row, q_c by +s and -c.
    let (qr_t, qc_t) = win.q_at(ti0, win.j_lo);
    // The tile's corner is within 600 pixels of the ego: far inside the plans' range.
    debug_assert!(qr_t.abs() < 2000.0 && qc_t.abs() < 2000.0);
    let plan = |q: f64| f64_int_bits(q * ONE_PLAN);
    let (qr_t, qc_t) = (
        plan(qr_t + PAD_ROWS_F) + BIAS_PLAN,
        plan(qc_t + PAD_COLS_F) + BIAS_PLAN,
    );
    let (r_col, r_row) = (plan(-win.c), plan(-win.s));
    let (c_col, c_row) = (plan(win.s), plan(-win.c));
    let range = |(lo, hi): (f64, f64)| (plan(lo), plan(hi));
    let (r_range, c_range) = (range(R_RANGE), range(C_RANGE));
    let in_range = |q: i64, (lo, hi): (i64, i64)| lo <= q && q < hi;
    let mut n = 0;
    for j in win.j_lo..=win.j_hi {
        let Some((_, ia, ib)) = win.row_run(j) else {
            continue;
        };
        let (na, nb) = ((ia - ti0) as usize, (ib - ti0) as usize);
        let dj = j - win.j_lo;
        let qr = qr_t + dj * r_row + na as i64 * r_col;
        let qc = qc_t + dj * c_row + na as i64 * c_col;
        let last = (nb - na) as i64;
        let fits = in_range(qr, r_range)
            & in_range(qr + last * r_col, r_range)
            & in_range(qc, c_range)
            & in_range(qc + last * c_col, c_range);
        plans[n].write(RowPlan {
            jl: (j - tj0) as usize,
            na,
            nb,
            b_lo: na / BLOCK,
            b_hi: nb / BLOCK + 1,
            q: fits.then_some(((qr >> PLAN_SHIFT) as i32, (qc >> PLAN_SHIFT) as i32)),
        });
        n += 1;
    }
    n
}

/// [`ShuffleTables`] broadcast to both halves of a register.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load_shuffles(t: &ShuffleTables) -> Shuffles {
    let mut out = [[_mm256_setzero_si256(); 5]; 3];
    for (channel, tables) in out.iter_mut().zip(&t.tables) {
        for (reg, table) in channel.iter_mut().zip(tables) {
            *reg = _mm256_broadcastsi128_si256(_mm_loadu_si128(table.as_ptr() as *const __m128i));
        }
    }
    out
}

/// The masks of each planned row, then the rule over them (a row behind: reading masks
/// stored a row earlier avoids a store-to-load forwarding stall on the 32-byte loads).
#[target_feature(enable = "avx2,popcnt")]
#[inline]
unsafe fn merge_rows<const ADD_SUB_ONLY: bool>(
    tile: &mut Tile,
    key: TileKey,
    win: &TileWindow,
    plans: &[RowPlan],
    masks: &PixelMasks,
    shuffles: &Shuffles,
) -> usize {
    let table = masks.padded();
    let data = tile.as_mut_bytes();
    let mut buf_a = RowMasks([0; ROW + BLOCK]);
    let mut buf_b = RowMasks([0; ROW + BLOCK]);
    let (mut cur, mut prev) = (&mut buf_a, &mut buf_b);
    let step_r = f64_int_bits(-win.c * ONE_FIX) as i32;
    let step_c = f64_int_bits(win.s * ONE_FIX) as i32;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let lane_r = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_r));
    let lane_c = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_c));
    let group_r = _mm256_set1_epi32(step_r.wrapping_mul(GROUP as i32));
    let group_c = _mm256_set1_epi32(step_c.wrapping_mul(GROUP as i32));
    let mut updated = 0usize;
    let mut pending: Option<&RowPlan> = None;
    for plan in plans {
        // The masks of columns [na, nb]: whole groups from na, then one ending at nb (it
        // overlaps the one before; it recomputes the same masks), or for a run shorter than a
        // group one group whose lanes past nb repeat nb's coordinates and store 0. The rest of
        // the buffer is 0: applying a row clears its blocks.
        let (na, nb) = (plan.na, plan.nb);
        let len = nb - na + 1;
        let out = cur.0.as_mut_ptr();
        match plan.q {
            Some((qr0, qc0)) if len >= GROUP => {
                let mut qr = _mm256_add_epi32(_mm256_set1_epi32(qr0), lane_r);
                let mut qc = _mm256_add_epi32(_mm256_set1_epi32(qc0), lane_c);
                for g in (na..).step_by(GROUP).take(len / GROUP) {
                    group(win, key, plan, g, qr, qc, table, out);
                    qr = _mm256_add_epi32(qr, group_r);
                    qc = _mm256_add_epi32(qc, group_c);
                }
                if len % GROUP != 0 {
                    let g = nb + 1 - GROUP;
                    let d = (g - na) as i32;
                    let qr = _mm256_add_epi32(
                        _mm256_set1_epi32(qr0.wrapping_add(d.wrapping_mul(step_r))),
                        lane_r,
                    );
                    let qc = _mm256_add_epi32(
                        _mm256_set1_epi32(qc0.wrapping_add(d.wrapping_mul(step_c))),
                        lane_c,
                    );
                    group(win, key, plan, g, qr, qc, table, out);
                }
            }
            Some((qr0, qc0)) => {
                let n = _mm256_min_epi32(lanes, _mm256_set1_epi32(len as i32 - 1));
                let qr = _mm256_add_epi32(
                    _mm256_set1_epi32(qr0),
                    _mm256_mullo_epi32(n, _mm256_set1_epi32(step_r)),
                );
                let qc = _mm256_add_epi32(
                    _mm256_set1_epi32(qc0),
                    _mm256_mullo_epi32(n, _mm256_set1_epi32(step_c)),
                );
                if near_integer(qr, qc) {
                    exact_span(win, key, plan.jl, na, nb, table, &mut cur.0);
                } else {
                    let keep = _mm_cvtsi64_si128((u64::MAX >> (64 - 8 * len)) as i64);
                    let v = _mm_and_si128(gather_group(qr, qc, table), keep);
                    _mm_storel_epi64(out.add(na) as *mut __m128i, v);
                }
            }
            None => exact_span(win, key, plan.jl, na, nb, table, &mut cur.0),
        }
        if let Some(p) = pending.replace(plan) {
            updated += apply_blocks::<ADD_SUB_ONLY>(data, p, prev, shuffles);
        }
        std::mem::swap(&mut cur, &mut prev);
    }
    if let Some(p) = pending {
        updated += apply_blocks::<ADD_SUB_ONLY>(data, p, prev, shuffles);
    }
    updated
}

/// Whether any lane of either biased coordinate is within [`NEAR_FIX`] of an integer.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn near_integer(qr: __m256i, qc: __m256i) -> bool {
    let frac_mask = _mm256_set1_epi32(FRAC_MASK);
    let xr = _mm256_and_si256(qr, frac_mask);
    let xc = _mm256_and_si256(qc, frac_mask);
    let x = _mm256_min_epi32(xr, xc);
    let near = _mm256_cmpgt_epi32(_mm256_set1_epi32(2 * NEAR_FIX), x);
    _mm256_testz_si256(near, near) == 0
}

/// The masks of 8 columns from their fixed-point coordinates in the padded mask table (row
/// and column there, both within it: the caller checked the row's range), in the low 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn gather_group(qr: __m256i, qc: __m256i, table: &[u8; PixelMasks::LEN]) -> __m128i {
    let r = _mm256_srli_epi32::<FRAC_BITS>(qr);
    let c = _mm256_srli_epi32::<FRAC_BITS>(qc);
    // r * STRIDE + c; cells outside the window hold 0.
    let offset = _mm256_add_epi32(
        _mm256_mullo_epi32(r, _mm256_set1_epi32(PixelMasks::STRIDE as i32)),
        c,
    );
    // One byte load per lane (cheaper here than the hardware gather), inserted into a vector
    // and stored as one 8-byte word: 8 byte stores per group filled the store queue, and the
    // rule's 32-byte loads of the row then waited for them to drain.
    // The offsets move to integer registers two at a time (one 64-bit move per pair: fewer
    // vector-to-integer transfers than one per lane).
    let lo = _mm256_castsi256_si128(offset);
    let hi = _mm256_extracti128_si256::<1>(offset);
    let pairs = [
        _mm_cvtsi128_si64(lo) as u64,
        _mm_extract_epi64::<1>(lo) as u64,
        _mm_cvtsi128_si64(hi) as u64,
        _mm_extract_epi64::<1>(hi) as u64,
    ];
    let mask = |n: usize| {
        let pair = pairs[n / 2];
        let offset = if n.is_multiple_of(2) {
            pair & 0xFFFF_FFFF
        } else {
            pair >> 32
        };
        i32::from(*table.get_unchecked(offset as usize))
    };
    let mut v = _mm_cvtsi32_si128(mask(0));
    v = _mm_insert_epi8::<1>(v, mask(1));
    v = _mm_insert_epi8::<2>(v, mask(2));
    v = _mm_insert_epi8::<3>(v, mask(3));
    v = _mm_insert_epi8::<4>(v, mask(4));
    v = _mm_insert_epi8::<5>(v, mask(5));
    v = _mm_insert_epi8::<6>(v, mask(6));
    _mm_insert_epi8::<7>(v, mask(7))
}

/// The masks of the 8 columns from column `g` of row `plan` whose biased coordinates are
/// `(qr, qc)`, stored at `out + g`: gathered, or by the exact expression near an integer.
#[target_feature(enable = "avx2")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn group(
    win: &TileWindow,
    key: TileKey,
    plan: &RowPlan,
    g: usize,
    qr: __m256i,
    qc: __m256i,
    table: &[u8; PixelMasks::LEN],
    out: *mut u8,
) {
    if near_integer(qr, qc) {
        let row = std::slice::from_raw_parts_mut(out, ROW);
        exact_span(win, key, plan.jl, g, g + GROUP - 1, table, row);
    } else {
        _mm_storel_epi64(out.add(g) as *mut __m128i, gather_group(qr, qc, table));
    }
}

/// DESIGN.md's exact expression for columns `[g, last]` of tile row `jl`, their masks stored
/// in `out[g..=last]`.
#[inline(never)]
fn exact_span(
    win: &TileWindow,
    key: TileKey,
    jl: usize,
    g: usize,
    last: usize,
    masks: &[u8],
    out: &mut [u8],
) {
    let dy = win.row_dy(key.j0() + jl as i64);
    for (n, m) in out.iter_mut().enumerate().take(last + 1).skip(g) {
        *m = win
            .exact_local(key.i0() + n as i64, dy)
            .map_or(0, |l| masks[l]);
    }
}

/// The rule over the blocks of row `p` of all three planes; `masks` holds the row's masks by
/// column (0, the identity, outside the window). Clears those blocks of `masks`; returns how
/// many pixels were inside the window. `ADD_SUB_ONLY`: the floor and clamps are the identity
/// ([`ShuffleTables::add_sub_only`]).
#[target_feature(enable = "avx2,popcnt")]
#[inline]
unsafe fn apply_blocks<const ADD_SUB_ONLY: bool>(
    data: &mut [u8],
    p: &RowPlan,
    masks: &mut RowMasks,
    op: &Shuffles,
) -> usize {
    debug_assert!(data.len() == 3 * TILE_PLANE && p.b_hi * BLOCK <= ROW);
    let ptr = data.as_mut_ptr().add(p.jl * ROW);
    let mut inside = 0;
    for b in p.b_lo..p.b_hi {
        let block = masks.0.as_mut_ptr().add(b * BLOCK) as *mut __m256i;
        let m = _mm256_load_si256(block);
        _mm256_store_si256(block, _mm256_setzero_si256());
        // Bit 3 (inside) of each mask to its byte's top bit.
        inside += _mm256_movemask_epi8(_mm256_slli_epi16::<4>(m)).count_ones() as usize;
        let at = [0, 1, 2].map(|k| ptr.add(k * TILE_PLANE + b * BLOCK) as *mut __m256i);
        // All three loads before any store (4K aliasing: the planes are 64 KiB apart).
        let v = [
            _mm256_loadu_si256(at[0]),
            _mm256_loadu_si256(at[1]),
            _mm256_loadu_si256(at[2]),
        ];
        for k in 0..3 {
            let op = &op[k];
            let mut x = v[k];
            if !ADD_SUB_ONLY {
                x = _mm256_max_epu8(x, _mm256_shuffle_epi8(op[0], m));
            }
            x = _mm256_subs_epu8(
                _mm256_adds_epu8(x, _mm256_shuffle_epi8(op[1], m)),
                _mm256_shuffle_epi8(op[2], m),
            );
            if !ADD_SUB_ONLY {
                x = _mm256_min_epu8(
                    _mm256_max_epu8(x, _mm256_shuffle_epi8(op[3], m)),
                    _mm256_shuffle_epi8(op[4], m),
                );
            }
            _mm256_storeu_si256(at[k], x);
        }
    }
    inside
}
