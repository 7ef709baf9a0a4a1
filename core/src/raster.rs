//! Local rasters `[3, 200, 100]` and their normative bit-packed wire form
//! (3 planes x 200 rows x 100 columns, row-major, LSB first: 7,500 bytes).

use crate::{CoreError, CHANNELS, LOCAL_COLS, LOCAL_ROWS};

/// Number of elements of a local raster: 3 x 200 x 100.
pub const LOCAL_LEN: usize = CHANNELS * LOCAL_ROWS * LOCAL_COLS;
/// Length of a bit-packed local raster in bytes.
pub const PACKED_LEN: usize = LOCAL_LEN / 8;
const PLANE: usize = LOCAL_ROWS * LOCAL_COLS;

#[inline]
fn flat(k: usize, r: usize, c: usize) -> usize {
    debug_assert!(k < CHANNELS && r < LOCAL_ROWS && c < LOCAL_COLS);
    k * PLANE + r * LOCAL_COLS + c
}

/// A binary local raster, `[3, 200, 100]` of 0/1, channel-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LocalRaster {
    values: Vec<u8>,
}

impl LocalRaster {
    /// An empty raster (all 0).
    pub fn zeros() -> Self {
        Self {
            values: vec![0; LOCAL_LEN],
        }
    }

    /// From `[3, 200, 100]` values, each 0 or 1.
    pub fn from_values(values: Vec<u8>) -> Result<Self, CoreError> {
        if values.len() != LOCAL_LEN {
            return Err(CoreError::WrongSize {
                what: "local raster",
                expected: LOCAL_LEN,
                got: values.len(),
            });
        }
        if let Some((index, &value)) = values.iter().enumerate().find(|(_, &v)| v > 1) {
            return Err(CoreError::NotBinary { index, value });
        }
        Ok(Self { values })
    }

    /// Unpacks the bit-packed wire form.
    pub fn from_packed(bits: &[u8]) -> Result<Self, CoreError> {
        check_packed(bits)?;
        let values = (0..LOCAL_LEN)
            .map(|b| (bits[b >> 3] >> (b & 7)) & 1)
            .collect();
        Ok(Self { values })
    }

    /// The bit-packed wire form (7,500 bytes).
    pub fn to_packed(&self) -> Vec<u8> {
        // Eight 0/1 bytes as one little-endian u64, gathered into one byte by a multiply: the
        // factor moves byte i's bit to bit 56 + i, and no two partial products overlap, so
        // there are no carries (values are 0/1 by construction).
        const GATHER: u64 = 0x0102_0408_1020_4080;
        let mut out = vec![0u8; PACKED_LEN];
        for (byte, v) in out.iter_mut().zip(self.values.chunks_exact(8)) {
            let x = u64::from_le_bytes(v.try_into().expect("chunks of 8"));
            *byte = (x.wrapping_mul(GATHER) >> 56) as u8;
        }
        out
    }

    /// Value of channel `k` at row `r`, column `c`.
    pub fn get(&self, k: usize, r: usize, c: usize) -> u8 {
        self.values[flat(k, r, c)]
    }

    /// Sets channel `k` at row `r`, column `c` (any non-zero `v` stores 1).
    pub fn set(&mut self, k: usize, r: usize, c: usize, v: u8) {
        self.values[flat(k, r, c)] = u8::from(v != 0);
    }

    /// The values, `[3, 200, 100]`.
    pub fn as_slice(&self) -> &[u8] {
        &self.values
    }

    /// Mutable values for writers in this crate that keep them 0/1 (the rasterizer).
    pub(crate) fn values_mut(&mut self) -> &mut [u8] {
        &mut self.values
    }

    /// Per-pixel channel masks for the merge kernel.
    pub fn pixel_masks(&self) -> PixelMasks {
        let mut masks = PixelMasks::empty_masks();
        for k in 0..CHANNELS {
            for r in 0..LOCAL_ROWS {
                let row = &mut masks[PixelMasks::index(r as isize, 0)..][..LOCAL_COLS];
                for (m, &v) in row
                    .iter_mut()
                    .zip(&self.values[flat(k, r, 0)..][..LOCAL_COLS])
                {
                    *m |= v << k;
                }
            }
        }
        PixelMasks { masks }
    }
}

fn check_packed(bits: &[u8]) -> Result<(), CoreError> {
    if bits.len() != PACKED_LEN {
        return Err(CoreError::WrongSize {
            what: "bit-packed raster",
            expected: PACKED_LEN,
            got: bits.len(),
        });
    }
    Ok(())
}

/// For each local pixel `(r, c)`: bit `k` set when channel `k` holds 1, and bit
/// [`PixelMasks::INSIDE`] set. The window is stored with a border of zero masks ("not in the
/// window") around it, [`PixelMasks::PAD_ROWS`] rows above and below and columns to a row
/// stride of [`PixelMasks::STRIDE`], so a kernel may look up a pixel a few cells outside the
/// window without a test.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelMasks {
    masks: Vec<u8>,
}

impl PixelMasks {
    /// Set in the mask of every pixel of the window.
    pub const INSIDE: u8 = 1 << 3;
    /// Zero rows above row 0 and below row 199.
    pub const PAD_ROWS: usize = 4;
    /// Zero columns left of column 0 and right of column 99.
    pub const PAD_COLS: usize = 4;
    /// Bytes from one local row to the next.
    pub const STRIDE: usize = LOCAL_COLS + 2 * Self::PAD_COLS;
    /// Bytes of the padded table.
    pub const LEN: usize = (LOCAL_ROWS + 2 * Self::PAD_ROWS) * Self::STRIDE;

    /// Position of local cell `(r, c)` in the padded table, for `r` in `[-4, 204)` and `c` in
    /// `[-4, 104)` (a zero mask outside the window).
    #[inline(always)]
    pub fn index(r: isize, c: isize) -> usize {
        debug_assert!(
            (-(Self::PAD_ROWS as isize)..(LOCAL_ROWS + Self::PAD_ROWS) as isize).contains(&r)
        );
        debug_assert!(
            (-(Self::PAD_COLS as isize)..(Self::STRIDE - Self::PAD_COLS) as isize).contains(&c)
        );
        (r + Self::PAD_ROWS as isize) as usize * Self::STRIDE
            + (c + Self::PAD_COLS as isize) as usize
    }

    /// The mask of window pixel `(r, c)`.
    #[inline]
    pub fn get(&self, r: usize, c: usize) -> u8 {
        assert!(
            r < LOCAL_ROWS && c < LOCAL_COLS,
            "({r}, {c}) outside the window"
        );
        self.masks[Self::index(r as isize, c as isize)]
    }

    /// The padded table ([`Self::LEN`] bytes, indexed by [`Self::index`]).
    #[inline]
    pub fn padded(&self) -> &[u8; Self::LEN] {
        self.masks
            .as_slice()
            .try_into()
            .expect("the table has LEN bytes")
    }

    fn empty_masks() -> Vec<u8> {
        let mut masks = vec![0; Self::LEN];
        for r in 0..LOCAL_ROWS {
            masks[Self::index(r as isize, 0)..][..LOCAL_COLS].fill(Self::INSIDE);
        }
        masks
    }

    /// Straight from the bit-packed wire form, without an intermediate raster: each 8 masks
    /// of a row are built from one byte of each channel's bits (by [`SPREAD`]) and stored once.
    pub fn from_packed(bits: &[u8]) -> Result<Self, CoreError> {
        check_packed(bits)?;
        // The planes with 16 zero bytes after, so every row's bits are one 16-byte read.
        let mut padded = [0u8; PACKED_LEN + 16];
        padded[..PACKED_LEN].copy_from_slice(bits);
        // Zero borders; every window row is written whole below.
        let mut masks = vec![0u8; Self::LEN];
        for r in 0..LOCAL_ROWS {
            // The row's 100 bits start at bit r * 100 of each plane (a nibble boundary).
            let first = r * LOCAL_COLS;
            let row_bytes = [0, 1, 2].map(|k| {
                let at = k * PLANE / 8 + first / 8;
                let word = u128::from_le_bytes(padded[at..at + 16].try_into().expect("16 bytes"));
                ((word >> (first % 8)) & ((1u128 << LOCAL_COLS) - 1)).to_le_bytes()
            });
            // 13 words of 8 masks; the last word's upper half lands in the right border, as 0
            // (the bits past column 99 are cleared above, and those masks get no INSIDE).
            let row = &mut masks[Self::index(r as isize, 0)..][..LOCAL_COLS.div_ceil(8) * 8];
            for (chunk, out) in row.chunks_exact_mut(8).enumerate() {
                let spread = |k: usize| SPREAD[usize::from(row_bytes[k][chunk])];
                let inside = if chunk < LOCAL_COLS / 8 {
                    INSIDE_X8
                } else {
                    INSIDE_X8 >> (8 * (8 - LOCAL_COLS % 8))
                };
                let word = inside | spread(0) | (spread(1) << 1) | (spread(2) << 2);
                out.copy_from_slice(&word.to_le_bytes());
            }
        }
        Ok(Self { masks })
    }
}

/// [`PixelMasks::INSIDE`] in each byte of a little-endian u64.
const INSIDE_X8: u64 = 0x0101_0101_0101_0101 * PixelMasks::INSIDE as u64;

/// For each byte `b`: a little-endian u64 whose byte `i` is bit `i` of `b` (0 or 1).
static SPREAD: [u64; 256] = {
    let mut table = [0u64; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            table[b] |= (((b >> i) & 1) as u64) << (8 * i);
            i += 1;
        }
        b += 1;
    }
    table
};

/// Raw retrieved values of a local window, `[3, 200, 100]` of u8, channel-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LocalValues {
    values: Vec<u8>,
}

impl LocalValues {
    /// All pixels at `v`.
    pub fn filled(v: u8) -> Self {
        Self {
            values: vec![v; LOCAL_LEN],
        }
    }

    /// Value of channel `k` at row `r`, column `c`.
    pub fn get(&self, k: usize, r: usize, c: usize) -> u8 {
        self.values[flat(k, r, c)]
    }

    /// The values, `[3, 200, 100]`.
    pub fn as_slice(&self) -> &[u8] {
        &self.values
    }

    /// Mutable values, `[3, 200, 100]`.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.values
    }

    /// Thresholded to 0/1: `v > s_th`.
    pub fn threshold(&self, s_th: u8) -> LocalRaster {
        let mut out = LocalRaster::zeros();
        self.threshold_into(s_th, &mut out);
        out
    }

    /// [`LocalValues::threshold`] into a caller's raster (no allocation).
    pub fn threshold_into(&self, s_th: u8, out: &mut LocalRaster) {
        for (o, &v) in out.values.iter_mut().zip(&self.values) {
            *o = u8::from(v > s_th);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_lsb_first_row_major() {
        let mut r = LocalRaster::zeros();
        r.set(0, 0, 0, 1);
        r.set(0, 0, 9, 1);
        r.set(2, 199, 99, 1);
        let bits = r.to_packed();
        assert_eq!(bits.len(), 7500);
        assert_eq!(bits[0], 0b0000_0001);
        assert_eq!(bits[1], 0b0000_0010);
        assert_eq!(bits[7499], 0b1000_0000);
        assert_eq!(LocalRaster::from_packed(&bits).unwrap(), r);
        let masks = PixelMasks::from_packed(&bits).unwrap();
        assert_eq!(masks, r.pixel_masks());
        assert_eq!(masks.get(199, 99), 0b100 | PixelMasks::INSIDE);
        assert_eq!(masks.get(0, 9), 0b1 | PixelMasks::INSIDE);
        assert_eq!(masks.get(0, 1), PixelMasks::INSIDE);
        // The border reads as outside the window.
        assert_eq!(masks.padded()[PixelMasks::index(-1, 5)], 0);
        assert_eq!(masks.padded()[PixelMasks::index(3, 100)], 0);
        assert_eq!(masks.padded()[PixelMasks::index(200, -4)], 0);
        assert_eq!(masks.padded()[PixelMasks::index(203, 103)], 0);
        assert_eq!(masks.padded()[PixelMasks::index(-4, -4)], 0);
    }

    #[test]
    fn masks_from_packed_equal_masks_from_raster() {
        for (seed, per_mille) in [(1u64, 1000u64), (2, 500), (3, 143)] {
            let r = crate::testing::pseudo_random_raster(seed, per_mille);
            let masks = PixelMasks::from_packed(&r.to_packed()).unwrap();
            assert_eq!(masks, r.pixel_masks(), "density {per_mille}/1000");
            for (row, c) in [(0, 0), (57, 99), (199, 96), (199, 99), (100, 3)] {
                let want =
                    (0..CHANNELS).fold(PixelMasks::INSIDE, |m, k| m | (r.get(k, row, c) << k));
                assert_eq!(masks.get(row, c), want);
            }
        }
    }

    #[test]
    fn rejects_bad_sizes_and_values() {
        assert!(matches!(
            LocalRaster::from_packed(&[0; 7499]),
            Err(CoreError::WrongSize { got: 7499, .. })
        ));
        let mut v = vec![0u8; LOCAL_LEN];
        v[42] = 2;
        assert_eq!(
            LocalRaster::from_values(v),
            Err(CoreError::NotBinary {
                index: 42,
                value: 2
            })
        );
    }
}
