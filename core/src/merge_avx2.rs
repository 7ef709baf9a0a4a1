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
use crate::{MergeLut, PixelMasks, Pose2, Tile, TileKey, LOCAL_ROWS, TILE_PLANE};

const _: () = assert!(PixelMasks::STRIDE.is_power_of_two());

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
/// The range of `q_r` and `q_c` (pixels) whose cells lie in the mask table's border, less a
/// margin for the fixed point's error; a row whose columns reach beyond (none does: a row's
/// run ends within 3 pixels of the window, its last group within 10) takes the exact path.
const R_MIN: f64 = -(PixelMasks::PAD_ROWS as f64) + 0.5;
const R_MAX: f64 = (LOCAL_ROWS + PixelMasks::PAD_ROWS) as f64 - 0.5;
const C_MIN: f64 = -(PixelMasks::PAD_COLS as f64) + 0.5;
const C_MAX: f64 = (PixelMasks::STRIDE - PixelMasks::PAD_COLS) as f64 - 0.5;
/// `log2(PixelMasks::STRIDE)`.
const STRIDE_SHIFT: i32 = PixelMasks::STRIDE.trailing_zeros() as i32;
/// Columns per group and bytes per block of the rule.
const GROUP: usize = 8;
const BLOCK: usize = 32;
/// Columns of a tile row.
const ROW: usize = crate::TILE_PX as usize;

/// A row's masks by tile column (0 outside the window), aligned for 32-byte loads, and a tail
/// for a last group of columns that runs past the row.
#[repr(C, align(32))]
struct RowMasks([u8; ROW + BLOCK]);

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
    let (ti0, tj0) = (key.i0(), key.j0());
    let masks_bytes = masks.padded();
    let origin = masks_bytes.as_ptr().add(PixelMasks::index(0, 0));
    let data = tile.as_mut_bytes();
    let mut buf_a = RowMasks([0; ROW + BLOCK]);
    let mut buf_b = RowMasks([0; ROW + BLOCK]);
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
        // Fill the masks of columns [na, nb] in groups of 8 from na (the last group may run
        // past the row into the buffer's tail, which is never applied); the rest of the
        // buffer is 0: applying a row clears its blocks.
        let groups = (nb - na) / GROUP + 1;
        let (qr0, qc0) = win.q_at(ia, j);
        let span = (groups * GROUP - 1) as f64;
        let (qr1, qc1) = (qr0 - win.c * span, qc0 + win.s * span);
        if [qr0, qr1].iter().all(|q| (R_MIN..R_MAX).contains(q))
            && [qc0, qc1].iter().all(|q| (C_MIN..C_MAX).contains(q))
        {
            let mut qr = _mm256_add_epi32(
                _mm256_set1_epi32(round_to_i64(qr0 * ONE_FIX) as i32),
                lane_r,
            );
            let mut qc = _mm256_add_epi32(
                _mm256_set1_epi32(round_to_i64(qc0 * ONE_FIX) as i32),
                lane_c,
            );
            for g in (na..).step_by(GROUP).take(groups) {
                if near_integer(qr, qc) {
                    exact_group(&win, dy, ti0 + g as i64, masks_bytes, &mut cur.0[g..]);
                } else {
                    gather_group(qr, qc, origin, cur.0.as_mut_ptr().add(g));
                }
                qr = _mm256_add_epi32(qr, group_r);
                qc = _mm256_add_epi32(qc, group_c);
            }
        } else {
            for g in (na..).step_by(GROUP).take(groups) {
                exact_group(&win, dy, ti0 + g as i64, masks_bytes, &mut cur.0[g..]);
            }
        }
        let row = Pending {
            row_base: Tile::index(0, 0, (j - tj0) as usize),
            b_lo,
            b_hi,
        };
        // Apply the rule to the previous row: reading masks stored a row earlier avoids a
        // store-to-load forwarding stall on the 32-byte loads.
        if let Some(p) = pending.replace(row) {
            updated += apply_blocks(data, p, prev, shuffles);
        }
        std::mem::swap(&mut cur, &mut prev);
    }
    if let Some(p) = pending {
        updated += apply_blocks(data, p, prev, shuffles);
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

/// The masks of 8 columns from their fixed-point local coordinates, stored at `out`; `origin`
/// points at local cell (0, 0) of the padded mask table, and every lane's cell lies within
/// the table's border (the caller checked the row's range).
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn gather_group(qr: __m256i, qc: __m256i, origin: *const u8, out: *mut u8) {
    let r = _mm256_srai_epi32::<FRAC_BITS>(qr);
    let c = _mm256_srai_epi32::<FRAC_BITS>(qc);
    // r * STRIDE + c; cells outside the window hold 0.
    let offset = _mm256_add_epi32(_mm256_slli_epi32::<STRIDE_SHIFT>(r), c);
    // One byte load per lane: cheaper here than the hardware gather.
    let mut lanes = [0i32; GROUP];
    _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, offset);
    for (n, &l) in lanes.iter().enumerate() {
        *out.add(n) = *origin.offset(l as isize);
    }
}

/// DESIGN.md's exact expression for the 8 columns from `i0`, their masks stored in `out[..8]`.
#[inline(never)]
fn exact_group(win: &TileWindow, dy: f64, i0: i64, masks: &[u8], out: &mut [u8]) {
    for (n, m) in out[..GROUP].iter_mut().enumerate() {
        *m = win.exact_local(i0 + n as i64, dy).map_or(0, |l| masks[l]);
    }
}

/// The rule over blocks `[b_lo, b_hi)` of one row of all three planes; `masks` holds the row's
/// masks by column (0, the identity, outside the window). Clears those blocks of `masks`;
/// returns how many pixels were inside the window.
#[target_feature(enable = "avx2,popcnt")]
#[inline]
unsafe fn apply_blocks(
    data: &mut [u8],
    p: Pending,
    masks: &mut RowMasks,
    t: &ShuffleTables,
) -> usize {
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
    let mut inside = 0;
    for b in p.b_lo..p.b_hi {
        let block = masks.0.as_mut_ptr().add(b * BLOCK) as *mut __m256i;
        let m = _mm256_load_si256(block);
        _mm256_store_si256(block, _mm256_setzero_si256());
        // Bit 3 (inside) of each mask to its byte's top bit.
        inside += _mm256_movemask_epi8(_mm256_slli_epi16::<4>(m)).count_ones() as usize;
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
    inside
}
