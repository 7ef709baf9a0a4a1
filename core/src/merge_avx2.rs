//! The merge kernel in AVX2 intrinsics, bit-exact to the portable one in `merge.rs`.
//!
//! Per tile row, 8 columns at a time: the local coordinates `(q_r, q_c)` (pixels, linear along
//! the row) in fixed point, 23 fractional bits in i32 lanes, one add per column group; their
//! floors by an arithmetic shift; the inside test and the local index in integer lanes; each
//! pixel's mask fetched by a masked hardware gather (lanes outside the window read nothing and
//! give 0). A group where either coordinate lies within 2^-15 of an integer, where the fixed
//! point's error (at most 1.6e-5 pixels over a row) could change the floor, is recomputed with
//! DESIGN.md's exact expression. The rule is then applied to whole 32-byte blocks of the row,
//! each pixel's operation looked up from its mask by one byte shuffle per parameter.

#![allow(unsafe_code)]

use std::arch::x86_64::*;

use crate::grid::round_to_i64;
use crate::merge::TileWindow;
use crate::policy::ShuffleTables;
use crate::{MergeLut, PixelMasks, Pose2, Tile, TileKey, LOCAL_COLS, LOCAL_ROWS, TILE_PLANE};

/// Fractional bits of the fixed-point coordinates.
const FRAC_BITS: i32 = 23;
/// One pixel in fixed point.
const ONE_FIX: f64 = (1u32 << FRAC_BITS) as f64;
/// Mask of the fractional bits.
const FRAC_MASK: i32 = (1 << FRAC_BITS) - 1;
/// Half-width of the band around an integer where the fixed-point floor is not trusted:
/// 2^-15 pixels, more than the worst error of the fixed point (2^-24 for rounding the start
/// and 2^-24 per column for rounding the step, over at most 255 columns: 1.53e-5 pixels) plus
/// the start's own error against DESIGN.md's expression (below 1e-7).
const NEAR_FIX: i32 = 1 << (FRAC_BITS - 15);
/// Beyond this many pixels from the window's centre a coordinate would not fit the fixed
/// point (|q| < 256); such rows, which a window never produces, take the exact path.
const Q_LIMIT: f64 = 250.0;
/// Columns per group and bytes per block of the rule.
const GROUP: usize = 8;
const BLOCK: usize = 32;
/// Columns of a tile row.
const ROW: usize = crate::TILE_PX as usize;

/// A row's masks by tile column (0 outside the window), aligned for 32-byte loads.
#[repr(C, align(32))]
struct RowMasks([u8; ROW]);

/// A row waiting for the rule: its masks are in the other buffer.
#[derive(Clone, Copy)]
struct Pending {
    /// Offset of the row in a plane.
    row_base: usize,
    /// Blocks `[b_lo, b_hi)` of 32 columns that hold its masks.
    b_lo: usize,
    b_hi: usize,
}

/// The kernel. The caller guarantees the CPU supports AVX2.
#[target_feature(enable = "avx2")]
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
    let (ti0, tj0) = (key.i0(), key.j0());
    let masks_bytes = masks.as_padded_slice();
    debug_assert!(masks_bytes.len() > PixelMasks::OUTSIDE);
    let data = tile.as_mut_bytes();
    let mut buf_a = RowMasks([0; ROW]);
    let mut buf_b = RowMasks([0; ROW]);
    let (mut cur, mut prev) = (&mut buf_a, &mut buf_b);
    let mut pending: Option<Pending> = None;
    let mut updated = 0usize;

    // Per column, q_r steps by -c and q_c by +s (pixels).
    let step_r = round_to_i64(-win.c * ONE_FIX) as i32;
    let step_c = round_to_i64(win.s * ONE_FIX) as i32;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let lane_r = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_r));
    let lane_c = _mm256_mullo_epi32(lanes, _mm256_set1_epi32(step_c));
    let group_r = _mm256_set1_epi32(step_r.wrapping_mul(GROUP as i32));
    let group_c = _mm256_set1_epi32(step_c.wrapping_mul(GROUP as i32));
    let shuffles = &lut.shuffles;

    for j in win.j_lo..=win.j_hi {
        let Some((dy, ia, ib)) = win.row_run(j) else {
            continue;
        };
        let (na, nb) = ((ia - ti0) as usize, (ib - ti0) as usize);
        let (b_lo, b_hi) = (na / BLOCK, nb / BLOCK + 1);
        // Fill the masks of columns [g_lo, g_hi) (the rest of the buffer is 0: applying a
        // row clears its blocks).
        let g_lo = na / GROUP * GROUP;
        let g_hi = (nb / GROUP + 1) * GROUP;
        let (qr0, qc0) = win.q_at(ti0 + g_lo as i64, j);
        let span = (g_hi - g_lo - 1) as f64;
        let (qr1, qc1) = (qr0 - win.c * span, qc0 + win.s * span);
        let inside_count = if [qr0, qr1, qc0, qc1].iter().all(|q| q.abs() < Q_LIMIT) {
            let mut qr = _mm256_add_epi32(
                _mm256_set1_epi32(round_to_i64(qr0 * ONE_FIX) as i32),
                lane_r,
            );
            let mut qc = _mm256_add_epi32(
                _mm256_set1_epi32(round_to_i64(qc0 * ONE_FIX) as i32),
                lane_c,
            );
            let mut count = 0usize;
            for g in (g_lo..g_hi).step_by(GROUP) {
                let (r, c) = (
                    _mm256_srai_epi32::<FRAC_BITS>(qr),
                    _mm256_srai_epi32::<FRAC_BITS>(qc),
                );
                if near_integer(qr, qc) {
                    count += exact_group(&win, dy, ti0 + g as i64, masks_bytes, &mut cur.0[g..]);
                } else {
                    count += gather_group(r, c, masks_bytes, cur.0.as_mut_ptr().add(g));
                }
                qr = _mm256_add_epi32(qr, group_r);
                qc = _mm256_add_epi32(qc, group_c);
            }
            count
        } else {
            exact_group_span(&win, dy, ti0, g_lo, g_hi, masks_bytes, &mut cur.0)
        };
        if inside_count == 0 {
            continue;
        }
        let row = Pending {
            row_base: Tile::index(0, 0, (j - tj0) as usize),
            b_lo,
            b_hi,
        };
        // Apply the rule to the previous row: reading masks stored a row earlier avoids a
        // store-to-load forwarding stall on the 32-byte loads.
        if let Some(p) = pending.replace(row) {
            apply_blocks(data, p, &mut prev.0, shuffles);
        }
        std::mem::swap(&mut cur, &mut prev);
        updated += inside_count;
    }
    if let Some(p) = pending {
        apply_blocks(data, p, &mut prev.0, shuffles);
    }
    updated
}

/// Whether any lane of either fixed-point coordinate is within [`NEAR_FIX`] of an integer.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn near_integer(qr: __m256i, qc: __m256i) -> bool {
    let frac_mask = _mm256_set1_epi32(FRAC_MASK);
    let shift = _mm256_set1_epi32(NEAR_FIX);
    let xr = _mm256_and_si256(_mm256_add_epi32(qr, shift), frac_mask);
    let xc = _mm256_and_si256(_mm256_add_epi32(qc, shift), frac_mask);
    let x = _mm256_min_epi32(xr, xc);
    let near = _mm256_cmpgt_epi32(_mm256_set1_epi32(2 * NEAR_FIX), x);
    _mm256_testz_si256(near, near) == 0
}

/// The masks of 8 columns from their local row and column floors, stored at `out`; returns
/// how many are inside the window.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn gather_group(r: __m256i, c: __m256i, masks: &[u8], out: *mut u8) -> usize {
    // Unsigned compares: negative floors are large.
    let in_r = _mm256_cmpeq_epi32(
        _mm256_min_epu32(r, _mm256_set1_epi32(LOCAL_ROWS as i32 - 1)),
        r,
    );
    let in_c = _mm256_cmpeq_epi32(
        _mm256_min_epu32(c, _mm256_set1_epi32(LOCAL_COLS as i32 - 1)),
        c,
    );
    let inside = _mm256_and_si256(in_r, in_c);
    let idx = _mm256_add_epi32(
        _mm256_mullo_epi32(r, _mm256_set1_epi32(LOCAL_COLS as i32)),
        c,
    );
    // The sentinel's index outside the window, then one byte load per lane: cheaper here than
    // the hardware gather.
    let idx = _mm256_blendv_epi8(_mm256_set1_epi32(PixelMasks::OUTSIDE as i32), idx, inside);
    let mut lanes = [0u32; GROUP];
    _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, idx);
    for (n, &l) in lanes.iter().enumerate() {
        // SAFETY: every lane is a local index or the sentinel's, both within `masks`.
        *out.add(n) = *masks.get_unchecked(l as usize);
    }
    _mm256_movemask_ps(_mm256_castsi256_ps(inside)).count_ones() as usize
}

/// DESIGN.md's exact expression for the 8 columns from `i0`, stored in `out[..8]`; returns how
/// many are inside the window.
#[inline(never)]
fn exact_group(win: &TileWindow, dy: f64, i0: i64, masks: &[u8], out: &mut [u8]) -> usize {
    let mut count = 0;
    for (n, m) in out[..GROUP].iter_mut().enumerate() {
        *m = match win.exact_local(i0 + n as i64, dy) {
            Some(l) => {
                count += 1;
                masks[l]
            }
            None => 0,
        };
    }
    count
}

/// [`exact_group`] over columns `[g_lo, g_hi)` of the tile row starting at `ti0`.
#[inline(never)]
fn exact_group_span(
    win: &TileWindow,
    dy: f64,
    ti0: i64,
    g_lo: usize,
    g_hi: usize,
    masks: &[u8],
    out: &mut [u8; ROW],
) -> usize {
    (g_lo..g_hi)
        .step_by(GROUP)
        .map(|g| exact_group(win, dy, ti0 + g as i64, masks, &mut out[g..]))
        .sum()
}

/// The rule over blocks `[b_lo, b_hi)` of one row of all three planes; `masks` holds the row's
/// masks by column (0, the identity, outside the window). Clears those blocks of `masks`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn apply_blocks(data: &mut [u8], p: Pending, masks: &mut [u8; ROW], t: &ShuffleTables) {
    debug_assert!(data.len() == 3 * TILE_PLANE && p.b_hi * BLOCK <= ROW);
    let mut tables = [[_mm256_setzero_si256(); 5]; 3];
    for (k, channel) in tables.iter_mut().enumerate() {
        for (param, table) in channel.iter_mut().enumerate() {
            *table = _mm256_broadcastsi128_si256(_mm_loadu_si128(
                t.tables[k][param].as_ptr() as *const __m128i
            ));
        }
    }
    let ptr = data.as_mut_ptr();
    for b in p.b_lo..p.b_hi {
        let block = masks.as_mut_ptr().add(b * BLOCK) as *mut __m256i;
        let m = _mm256_load_si256(block);
        _mm256_store_si256(block, _mm256_setzero_si256());
        let at =
            [0, 1, 2].map(|k| ptr.add(k * TILE_PLANE + p.row_base + b * BLOCK) as *mut __m256i);
        // All three loads before any store (4K aliasing: the planes are 64 KiB apart).
        let v = [
            _mm256_loadu_si256(at[0]),
            _mm256_loadu_si256(at[1]),
            _mm256_loadu_si256(at[2]),
        ];
        for k in 0..3 {
            let op = &tables[k];
            let x = if t.add_sub_only {
                v[k]
            } else {
                _mm256_max_epu8(v[k], _mm256_shuffle_epi8(op[0], m))
            };
            let x = _mm256_subs_epu8(
                _mm256_adds_epu8(x, _mm256_shuffle_epi8(op[1], m)),
                _mm256_shuffle_epi8(op[2], m),
            );
            let x = if t.add_sub_only {
                x
            } else {
                _mm256_min_epu8(
                    _mm256_max_epu8(x, _mm256_shuffle_epi8(op[3], m)),
                    _mm256_shuffle_epi8(op[4], m),
                )
            };
            _mm256_storeu_si256(at[k], x);
        }
    }
}
