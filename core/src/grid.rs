//! The normative grids of `docs/DESIGN.md`: global pixels, tiles, channels and the local window.

/// Global pixel size in metres.
pub const RES_M: f64 = 0.3;
/// Tile side in pixels.
pub const TILE_PX: i64 = 256;
/// Number of raster channels: 0 = divider, 1 = ped_crossing, 2 = boundary.
pub const CHANNELS: usize = 3;
/// Channel names, indexed by channel.
pub const CHANNEL_NAMES: [&str; CHANNELS] = ["divider", "ped_crossing", "boundary"];
/// Local window rows (along ego x, row 0 at the front).
pub const LOCAL_ROWS: usize = 200;
/// Local window columns (along ego y, column 0 at the left).
pub const LOCAL_COLS: usize = 100;
/// Half of the window's extent along ego x, metres.
pub const LOCAL_HALF_LENGTH_M: f64 = 30.0;
/// Half of the window's extent along ego y, metres.
pub const LOCAL_HALF_WIDTH_M: f64 = 15.0;

/// `floor(v)` as an integer, exact for `|v| < 2^62` (faster than a libm call on baseline x86-64).
#[inline(always)]
pub fn fast_floor(v: f64) -> i64 {
    let t = v as i64;
    t - i64::from((t as f64) > v)
}

/// `1 / 0.3`: pixels per metre.
pub(crate) const INV_RES: f64 = 1.0 / RES_M;
/// Distance from an integer below which a multiplied quotient is re-checked by division.
const NEAR_INTEGER: f64 = 1e-6;

/// 1.5 * 2^52: adding it rounds any |x| < 2^51 to an integer held in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// `floor(v / 0.3)` without a division, and whether it must be recomputed exactly.
///
/// Multiplies by the reciprocal and rounds `q - 0.5` to the nearest integer with pure float
/// arithmetic (no branches, no saturating casts, so loops over it vectorize). The product
/// differs from the quotient by a few ulps (< 1e-7 at 1e8 m), so away from integers the two
/// floors agree; within 1e-6 of an integer the flag is set and the caller divides.
#[inline(always)]
pub fn floor_div_res_approx(v: f64) -> (i64, bool) {
    let (f, near) = floor_div_res_approx_f64(v);
    (f64_int_bits(f), near)
}

/// [`floor_div_res_approx`] with the floor as an (integral) f64, for loops that stay in floats.
#[inline(always)]
pub fn floor_div_res_approx_f64(v: f64) -> (f64, bool) {
    floor_near(v * INV_RES, NEAR_INTEGER)
}

/// `floor(q)` as an (integral) f64 by pure float arithmetic (rounds `q - 0.5` to the nearest
/// integer), and whether `q` is within `near` of an integer, where that rounding may differ
/// from the exact floor of the quantity `q` approximates.
#[inline(always)]
#[allow(clippy::manual_range_contains)] // `|` on comparisons keeps callers' loops branch-free
pub(crate) fn floor_near(q: f64, near: f64) -> (f64, bool) {
    let f = ((q - 0.5) + ROUND_MAGIC) - ROUND_MAGIC;
    let frac = q - f;
    (f, (frac < near) | (frac > 1.0 - near))
}

/// An f64 with `|f| < 2^51` as an integer, without a saturating cast: exact for an integral
/// `f`, otherwise `f` rounded to the nearest integer (ties to even).
#[inline(always)]
pub fn f64_int_bits(f: f64) -> i64 {
    (f + ROUND_MAGIC).to_bits() as i64 - ROUND_MAGIC.to_bits() as i64
}

/// `floor(v / 0.3)`, bit-for-bit the value of the division, for `|v| <= 1e8`.
#[inline(always)]
pub fn floor_div_res(v: f64) -> i64 {
    match floor_div_res_approx(v) {
        (f, false) => f,
        (_, true) => fast_floor(v / RES_M),
    }
}

/// Ego x of the centre of local row `r`: `30 - (r + 0.5) * 0.3`.
#[inline]
pub fn local_row_centre_x_m(r: usize) -> f64 {
    LOCAL_HALF_LENGTH_M - (r as f64 + 0.5) * RES_M
}

/// Ego y of the centre of local column `c`: `15 - (c + 0.5) * 0.3`.
#[inline]
pub fn local_col_centre_y_m(c: usize) -> f64 {
    LOCAL_HALF_WIDTH_M - (c as f64 + 0.5) * RES_M
}

/// A global pixel `(i, j)`: it covers `[i*res, (i+1)*res) x [j*res, (j+1)*res)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PixelIndex {
    /// Index along the map's x axis.
    pub i: i64,
    /// Index along the map's y axis.
    pub j: i64,
}

impl PixelIndex {
    /// The pixel containing the map point `(x_m, y_m)`.
    #[inline]
    pub fn of_point(x_m: f64, y_m: f64) -> Self {
        Self {
            i: floor_div_res(x_m),
            j: floor_div_res(y_m),
        }
    }

    /// Map coordinates of the pixel centre.
    #[inline]
    pub fn centre_m(self) -> (f64, f64) {
        ((self.i as f64 + 0.5) * RES_M, (self.j as f64 + 0.5) * RES_M)
    }

    /// The tile holding this pixel.
    #[inline]
    pub fn tile(self) -> TileKey {
        TileKey {
            tx: (self.i >> 8) as i32,
            ty: (self.j >> 8) as i32,
        }
    }
}

/// A tile `(tx, ty) = (floor(i/256), floor(j/256))`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TileKey {
    /// Tile index along x.
    pub tx: i32,
    /// Tile index along y.
    pub ty: i32,
}

impl TileKey {
    /// A tile key.
    pub const fn new(tx: i32, ty: i32) -> Self {
        Self { tx, ty }
    }

    /// Global index of the tile's first pixel column (`i`).
    #[inline]
    pub fn i0(self) -> i64 {
        i64::from(self.tx) * TILE_PX
    }

    /// Global index of the tile's first pixel row (`j`).
    #[inline]
    pub fn j0(self) -> i64 {
        i64::from(self.ty) * TILE_PX
    }
}

impl std::fmt::Display for TileKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.tx, self.ty)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_floor_matches_floor() {
        for v in [
            -3.5, -3.0, -2.9999, -0.0, 0.0, 1e-300, -1e-300, 0.5, 7.0, 1e12, -1e12,
        ] {
            assert_eq!(fast_floor(v), v.floor() as i64, "{v}");
        }
    }

    #[test]
    fn floor_div_res_matches_division() {
        let mut x = 0x1234_5678_9abc_def0u64;
        for n in 0..200_000i64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            // Random values, and values right at multiples of 0.3 (+- a few ulps).
            let base = (n % 2000 - 1000) as f64 * RES_M;
            let vals = [
                (u - 0.5) * 2e8,
                (u - 0.5) * 200.0,
                base,
                f64::from_bits(base.to_bits() + 1),
                f64::from_bits(base.to_bits().wrapping_sub(1)),
                base + 30.0 - 0.15,
            ];
            for v in vals.into_iter().filter(|v| v.is_finite()) {
                let exact = (v / RES_M).floor() as i64;
                assert_eq!(floor_div_res(v), exact, "{v:e}");
                let (approx, near) = floor_div_res_approx(v);
                assert!(near || approx == exact, "{v:e}");
            }
        }
    }

    #[test]
    fn negative_pixels_and_tiles() {
        let p = PixelIndex::of_point(-0.01, -76.8);
        assert_eq!((p.i, p.j), (-1, -256));
        assert_eq!(p.tile(), TileKey::new(-1, -1));
        let p = PixelIndex::of_point(76.8, 0.0);
        assert_eq!(p.tile(), TileKey::new(1, 0));
        assert_eq!(TileKey::new(-2, 3).i0(), -512);
    }

    #[test]
    fn window_centres() {
        assert!((local_row_centre_x_m(0) - 29.85).abs() < 1e-12);
        assert!((local_row_centre_x_m(199) + 29.85).abs() < 1e-12);
        assert!((local_col_centre_y_m(0) - 14.85).abs() < 1e-12);
        assert!((local_col_centre_y_m(99) + 14.85).abs() < 1e-12);
    }
}
