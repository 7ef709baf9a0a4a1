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
            for (m, &v) in masks
                .iter_mut()
                .zip(&self.values[k * PLANE..(k + 1) * PLANE])
            {
                *m |= v << k;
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

/// For each local pixel `r * 100 + c`: bit `k` set when channel `k` holds 1, and bit
/// [`PixelMasks::INSIDE`] set; one more entry, index [`PixelMasks::OUTSIDE`], is 0 and stands
/// for "not in the window", so the kernel reads masks without a branch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelMasks {
    masks: Vec<u8>,
}

impl PixelMasks {
    /// Set in the mask of every pixel of the window.
    pub const INSIDE: u8 = 1 << 3;
    /// Index of the sentinel entry (outside the window).
    pub const OUTSIDE: usize = PLANE;

    /// Zero bytes after the sentinel, so a kernel may read 4 bytes at any local index.
    const PADDING: usize = 3;

    fn empty_masks() -> Vec<u8> {
        let mut masks = vec![Self::INSIDE; PLANE + 1 + Self::PADDING];
        masks[PLANE..].fill(0);
        masks
    }

    /// Straight from the bit-packed wire form, without an intermediate raster.
    pub fn from_packed(bits: &[u8]) -> Result<Self, CoreError> {
        check_packed(bits)?;
        let mut masks = Self::empty_masks();
        for k in 0..CHANNELS {
            let plane = &bits[k * PLANE / 8..(k + 1) * PLANE / 8];
            for (chunk, &byte) in masks.chunks_exact_mut(8).zip(plane) {
                if byte != 0 {
                    for (bit, m) in chunk.iter_mut().enumerate() {
                        *m |= ((byte >> bit) & 1) << k;
                    }
                }
            }
        }
        Ok(Self { masks })
    }

    /// The masks, indexed by `r * 100 + c`, then the sentinel.
    #[inline]
    pub fn as_slice(&self) -> &[u8] {
        &self.masks[..=PLANE]
    }

    /// [`Self::as_slice`] followed by 3 zero bytes (for 4-byte gathers at any local index).
    #[inline]
    pub(crate) fn as_padded_slice(&self) -> &[u8] {
        &self.masks
    }
}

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
        assert_eq!(masks.as_slice()[19999], 0b100 | PixelMasks::INSIDE);
        assert_eq!(masks.as_slice()[PixelMasks::OUTSIDE], 0);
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
