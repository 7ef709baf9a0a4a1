//! One tile: 3 planes of 256 x 256 u8, channel-major, row = j, column = i inside the tile.

use crate::{codec, CoreError, CHANNELS, TILE_PX};

/// Pixels in one plane of a tile.
pub const TILE_PLANE: usize = (TILE_PX * TILE_PX) as usize;
/// Bytes of a tile's raw planes.
pub const TILE_BYTES: usize = CHANNELS * TILE_PLANE;

/// The raw planes of a tile.
#[derive(Clone, PartialEq, Eq)]
pub struct Tile {
    data: Box<[u8]>,
}

impl std::fmt::Debug for Tile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tile").finish_non_exhaustive()
    }
}

impl Tile {
    /// A tile with every pixel at `v` (the policy's initial value for a new tile).
    pub fn filled(v: u8) -> Self {
        Self {
            data: vec![v; TILE_BYTES].into_boxed_slice(),
        }
    }

    /// From raw planes (`TILE_BYTES` long).
    pub fn from_bytes(data: Vec<u8>) -> Result<Self, CoreError> {
        if data.len() != TILE_BYTES {
            return Err(CoreError::WrongSize {
                what: "tile",
                expected: TILE_BYTES,
                got: data.len(),
            });
        }
        Ok(Self {
            data: data.into_boxed_slice(),
        })
    }

    /// Flat index of channel `k`, in-tile column `il`, in-tile row `jl`.
    #[inline(always)]
    pub fn index(k: usize, il: usize, jl: usize) -> usize {
        k * TILE_PLANE + jl * TILE_PX as usize + il
    }

    /// Value of channel `k` at in-tile column `il`, row `jl`.
    #[inline]
    pub fn get(&self, k: usize, il: usize, jl: usize) -> u8 {
        self.data[Self::index(k, il, jl)]
    }

    /// The raw planes.
    #[inline]
    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }

    /// The raw planes, mutable.
    #[inline]
    pub fn as_mut_bytes(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// zstd-compressed planes (the wire and storage form).
    pub fn encode_zstd(&self, level: i32) -> Vec<u8> {
        codec::compress(&self.data, level)
    }

    /// From zstd-compressed planes, bounded to exactly `TILE_BYTES`.
    pub fn decode_zstd(data: &[u8]) -> Result<Self, CoreError> {
        Self::from_bytes(codec::decompress_exact(data, TILE_BYTES, "zstd tile")?)
    }
}
