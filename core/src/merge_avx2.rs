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

use crate::grid::round_to_i64;
use crate::merge::TileWindow;
use crate::policy::ShuffleTables;
use crate::{MergeLut, PixelMasks, Pose2, Tile, TileKey, LOCAL_ROWS, TILE_PLANE};

/// Fractional bits of the fixed-point coordinates.
const FRAC_BITS: i32 = 23;
/// One pixel in the lanes' fixed point.
const ONE_FIX: f64 = (1u32 << FRAC_BITS) as f64;
/// Mask of the fractional bits.
const FRAC_MASK: i32 = (1 << FRAC_BITS) - 1;
/// Half-width of the band around an integer where the fixed-point floor is not trusted:
/// 2^-15 pixels, more than the worst error of the lanes (2^-24 for rounding the plan, 1e-12
/// for the plan's f64 arithmetic, and 2^-24 per column for rounding the lanes' step, over at
/// most 255 columns: below 1.54e-5 pixels in all) plus the plan's own error against
/// DESIGN.md's expression (below 1e-7).
const NEAR_FIX: i32 = 1 << (FRAC_BITS - 15);
// The lanes hold `q + pad + 2^-15`: with the bias, "near an integer" is a fraction below
// `2 * NEAR_FIX`, and away from one the floor of the biased value is that of `q + pad`.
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
/// for a last group of columns that runs past the row.
#[repr(C, align(32))]
struct RowMasks([u8; ROW + BLOCK]);

/// A row of the tile, planned: where its run lies and its coordinates at the run's start.
#[derive(Clone, Copy)]
struct RowPlan {
    /// The row in the tile.
    jl: usize,
    /// Blocks `[b_lo, b_hi)` of 32 columns that hold the run.
    b_lo: usize,
    b_hi: usize,
    /// `q_r` and `q_c` at the run's start, biased (2^-15, the table's border) in the lanes'
    /// fixed point; `None` when a group of the run would leave the mask table.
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
    // Not initialized (a memset would cost more than the planning): `plan_rows` writes every
    // row it returns.
    let mut plans = MaybeUninit::<Plans>::uninit();
    let n_rows = plan_rows(&win, key, plans.as_mut_ptr());
    let plans = &*plans.as_ptr();
    let shuffles = load_shuffles(&lut.shuffles);
    if lut.shuffles.add_sub_only {
        merge_rows::<true>(tile, key, &win, plans, n_rows, masks, &shuffles)
    } else {
        merge_rows::<false>(tile, key, &win, plans, n_rows, masks, &shuffles)
    }
}

/// The tile's rows from the footprint's first, planned 4 at a time in f64 lanes: per row `k`
/// (tile row `j_lo + k`), the run `[na, nb]` (`na > nb` when the window misses the row) and
/// the biased fixed-point coordinates at `na`; `flags[k / 4]` bit `k % 4` says the row's
/// coordinates fit the mask table.
struct Plans {
    na: [i32; PLAN_ROWS],
    nb: [i32; PLAN_ROWS],
    qr: [i32; PLAN_ROWS],
    qc: [i32; PLAN_ROWS],
    fits: [u8; PLAN_ROWS / 4],
}

/// Rows of [`Plans`]: a tile's, rounded up to whole vectors.
const PLAN_ROWS: usize = ROW + 4;

/// Plans rows `[0, n)` of `win` into `plans`; returns `n`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn plan_rows(win: &TileWindow, key: TileKey, plans: *mut Plans) -> usize {
    let n_rows = (win.j_hi - win.j_lo + 1) as usize;
    let (lo_sides, hi_sides, (i_lo, i_hi)) = win.run_bounds();
    // The coordinates at (first column, first row) of the tile, biased, in pixels; per column
    // q_r steps by -c and q_c by +s, per row by -s and -c.
    let (qr_t, qc_t) = win.q_at(key.i0(), win.j_lo);
    let bias = f64::from(NEAR_FIX) / ONE_FIX;
    let f = _mm256_set1_pd;
    let (qr_t, qc_t) = (f(qr_t + PAD_ROWS_F + bias), f(qc_t + PAD_COLS_F + bias));
    let (r_col, r_row, c_col, c_row) = (f(-win.c), f(-win.s), f(win.s), f(-win.c));
    let line =
        |(start, step): (f64, f64), n: __m256d| _mm256_add_pd(f(start), _mm256_mul_pd(f(step), n));
    let in_range = |q: __m256d, (lo, hi): (f64, f64)| {
        _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(q, f(lo)),
            _mm256_cmp_pd::<_CMP_LT_OQ>(q, f(hi)),
        )
    };
    let one_fix = f(ONE_FIX);
    for k in (0..n_rows).step_by(4) {
        let n = _mm256_add_pd(f(k as f64), _mm256_setr_pd(0.0, 1.0, 2.0, 3.0));
        let lo = _mm256_max_pd(line(lo_sides[0], n), line(lo_sides[1], n));
        let hi = _mm256_min_pd(line(hi_sides[0], n), line(hi_sides[1], n));
        let missed = _mm256_cmp_pd::<_CMP_GT_OQ>(lo, hi);
        // Rounded, clamped first so they convert exactly, then widened by 2 pixels and cut to
        // the footprint (see `TileWindow::row_run`).
        let round = |v: __m256d| {
            _mm256_cvtpd_epi32(_mm256_round_pd::<
                { _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC },
            >(v))
        };
        let ia = round(_mm256_min_pd(_mm256_max_pd(lo, f(-4.0)), f(300.0)));
        let ib = round(_mm256_min_pd(_mm256_max_pd(hi, f(-4.0)), f(260.0)));
        let ia = _mm_max_epi32(
            _mm_sub_epi32(ia, _mm_set1_epi32(2)),
            _mm_set1_epi32(i_lo as i32),
        );
        let ib = _mm_min_epi32(
            _mm_add_epi32(ib, _mm_set1_epi32(2)),
            _mm_set1_epi32(i_hi as i32),
        );
        // A missed row gets na = 1 > nb = 0.
        let missed = _mm_or_si128(
            _mm_cmpgt_epi32(ia, ib),
            _mm256_cvtpd_epi32(_mm256_and_pd(missed, f(-1.0))),
        );
        let na = _mm_blendv_epi8(ia, _mm_set1_epi32(1), missed);
        let nb = _mm_blendv_epi8(ib, _mm_setzero_si128(), missed);
        let na_f = _mm256_cvtepi32_pd(na);
        let len_f = _mm256_cvtepi32_pd(_mm_sub_epi32(nb, na));
        let qr = _mm256_add_pd(
            _mm256_add_pd(qr_t, _mm256_mul_pd(r_row, n)),
            _mm256_mul_pd(r_col, na_f),
        );
        let qc = _mm256_add_pd(
            _mm256_add_pd(qc_t, _mm256_mul_pd(c_row, n)),
            _mm256_mul_pd(c_col, na_f),
        );
        let fits = _mm256_and_pd(
            _mm256_and_pd(
                in_range(qr, R_RANGE),
                in_range(_mm256_add_pd(qr, _mm256_mul_pd(r_col, len_f)), R_RANGE),
            ),
            _mm256_and_pd(
                in_range(qc, C_RANGE),
                in_range(_mm256_add_pd(qc, _mm256_mul_pd(c_col, len_f)), C_RANGE),
            ),
        );
        let p = &mut *plans;
        _mm_storeu_si128(p.na.as_mut_ptr().add(k) as *mut __m128i, na);
        _mm_storeu_si128(p.nb.as_mut_ptr().add(k) as *mut __m128i, nb);
        // Out of the table's range the conversion may saturate; such rows take the exact path.
        _mm_storeu_si128(
            p.qr.as_mut_ptr().add(k) as *mut __m128i,
            _mm256_cvtpd_epi32(_mm256_mul_pd(qr, one_fix)),
        );
        _mm_storeu_si128(
            p.qc.as_mut_ptr().add(k) as *mut __m128i,
            _mm256_cvtpd_epi32(_mm256_mul_pd(qc, one_fix)),
        );
        p.fits[k / 4] = _mm256_movemask_pd(fits) as u8;
    }
    n_rows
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
    plans: &Plans,
    n_rows: usize,
    masks: &PixelMasks,
    shuffles: &Shuffles,
) -> usize {
    let table = masks.padded();
    let data = tile.as_mut_bytes();
    let mut buf_a = RowMasks([0; ROW + BLOCK]);
    let mut buf_b = RowMasks([0; ROW + BLOCK]);
    let (mut cur, mut prev) = (&mut buf_a, &mut buf_b);
    let step_r = round_to_i64(-win.c * ONE_FIX) as i32;
    let step_c = round_to_i64(win.s * ONE_FIX) as i32;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let lane_r = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_r));
    let lane_c = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_c));
    let group_r = _mm256_set1_epi32(step_r.wrapping_mul(GROUP as i32));
    let group_c = _mm256_set1_epi32(step_c.wrapping_mul(GROUP as i32));
    let mut updated = 0usize;
    let mut pending: Option<RowPlan> = None;
    let jl0 = (win.j_lo - key.j0()) as usize;
    for k in 0..n_rows {
        let (na, nb) = (plans.na[k], plans.nb[k]);
        if na > nb {
            continue;
        }
        let (na, nb) = (na as usize, nb as usize);
        let plan = &RowPlan {
            jl: jl0 + k,
            b_lo: na / BLOCK,
            b_hi: nb / BLOCK + 1,
            q: (plans.fits[k / 4] & (1 << (k % 4)) != 0).then(|| (plans.qr[k], plans.qc[k])),
        };
        // The masks of columns [na, nb]: whole groups from na, then one ending at nb (it
        // overlaps the one before; it recomputes the same masks), or for a run shorter than a
        // group one group whose lanes past nb repeat nb's coordinates and store 0. The rest of
        // the buffer is 0: applying a row clears its blocks.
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
        if let Some(p) = pending.replace(*plan) {
            updated += apply_blocks::<ADD_SUB_ONLY>(data, &p, prev, shuffles);
        }
        std::mem::swap(&mut cur, &mut prev);
    }
    if let Some(p) = pending {
        updated += apply_blocks::<ADD_SUB_ONLY>(data, &p, prev, shuffles);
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
