//! The context model of compact updates' format 2 (DESIGN.md "Compact uploads"): the palette
//! indices of every listed tile, coded in order with the binary range coder of
//! [`crate::rangecode`].
//!
//! Each index `s` is coded in the tile layout (channel `k`, then row `j`, then column `i`) as
//! up to three binary decisions, `s != 0`, `s != 1`, `s != 2`, then, for `s >= 3`, whether it
//! repeats the west, north, north-west or north-east index (those at least 3, each value once,
//! one model per channel and neighbour), and if none, the 8 bits of `s - 3` (most significant
//! first, one adaptive bit tree per channel). Each of the first three decisions has
//! its own contexts, per channel, from the indices already coded at the 11 neighbours of
//! [`REACH`] (0 outside the tile):
//! - `s != 0`: the same pixel in channel `k - 1` is not 0 (0 for channel 0), each neighbour
//!   is not 0, and the footprint ([`crate::footprint`]) reaches the pixel: where the drive saw
//!   (the edge of the area is then nearly free) and where it did not;
//! - `s != 1`: the west neighbour is 0, each neighbour is at least 2 (the strokes: hits under
//!   a vote);
//! - `s != 2`: each neighbour is at least 3.
//!
//! Strokes, crossings and the area's edge then cost a few bits per row instead of zstd's few
//! bytes.

use crate::rangecode::{BitCoder, BitModel, Decoder, Encoder};
use crate::{CHANNELS, TILE_PLANE, TILE_PX};

const SIDE: usize = TILE_PX as usize;
/// Contexts per channel and decision: at most 13 bits.
const CONTEXTS: usize = 1 << 13;

/// The adaptive state both sides keep across the tiles of one update.
struct Model {
    tree: [Vec<BitModel>; 3],
    repeat: [[BitModel; 4]; CHANNELS],
    literal: Vec<[BitModel; 256]>,
}

impl Model {
    fn new() -> Self {
        Self {
            tree: std::array::from_fn(|_| vec![BitModel::default(); CHANNELS * CONTEXTS]),
            repeat: [[BitModel::default(); 4]; CHANNELS],
            literal: vec![[BitModel::default(); 256]; CHANNELS],
        }
    }
}

/// The neighbours of a pixel's contexts, `(di, dj)` from it, in the order their bits are
/// taken (most significant first): west, two and three west, north, north-west, north-east,
/// then two west and two east of north, two north, and its west and east.
const REACH: [(isize, isize); 11] = [
    (-1, 0),
    (-2, 0),
    (-3, 0),
    (0, -1),
    (-1, -1),
    (1, -1),
    (-2, -1),
    (2, -1),
    (0, -2),
    (-1, -2),
    (1, -2),
];

/// The contexts of channel `k`'s pixel `(i, j)` in `index` (a whole tile, decoded up to
/// there; `seen` its footprint mask) for the three decisions, as indices into the models.
#[inline]
fn contexts(index: &[u8], seen: &[u8], k: usize, i: usize, j: usize) -> [usize; 3] {
    let plane = &index[k * TILE_PLANE..(k + 1) * TILE_PLANE];
    let at = |di: isize, dj: isize| -> u8 {
        let (ii, jj) = (i as isize + di, j as isize + dj);
        if ii < 0 || jj < 0 || ii >= SIDE as isize {
            0
        } else {
            plane[jj as usize * SIDE + ii as usize]
        }
    };
    let prev = if k > 0 {
        index[(k - 1) * TILE_PLANE + j * SIDE + i]
    } else {
        0
    };
    let (mut c0, mut c1, mut c2) = (usize::from(prev != 0), usize::from(at(-1, 0) == 0), 0usize);
    for &(di, dj) in &REACH {
        let v = at(di, dj);
        c0 = c0 * 2 + usize::from(v != 0);
        c1 = c1 * 2 + usize::from(v >= 2);
        c2 = c2 * 2 + usize::from(v >= 3);
    }
    c0 = c0 << 1 | usize::from(seen[j * SIDE + i]);
    let base = k * CONTEXTS;
    [base + c0, base + c1, base + c2]
}

/// Codes or reads (`coder`) the index of channel `k`'s pixel `(i, j)`: `s` when coding.
#[inline]
fn code_index<B: BitCoder>(
    coder: &mut B,
    model: &mut Model,
    index: &[u8],
    seen: &[u8],
    (k, i, j): (usize, usize, usize),
    s: u8,
) -> usize {
    let c = contexts(index, seen, k, i, j);
    for (d, c) in c.into_iter().enumerate() {
        if !coder.bit(&mut model.tree[d][c], usize::from(s) != d) {
            return d;
        }
    }
    // s >= 3: first whether it repeats a neighbour (west, north, north-west, north-east; each
    // value once, those >= 3 only), then its 8 bits.
    let plane = &index[k * TILE_PLANE..(k + 1) * TILE_PLANE];
    let near = [
        (i > 0).then(|| plane[j * SIDE + i - 1]),
        (j > 0).then(|| plane[(j - 1) * SIDE + i]),
        (i > 0 && j > 0).then(|| plane[(j - 1) * SIDE + i - 1]),
        (i + 1 < SIDE && j > 0).then(|| plane[(j - 1) * SIDE + i + 1]),
    ];
    let mut tried = [0u8; 4];
    let mut n_tried = 0;
    for (slot, v) in near.into_iter().enumerate() {
        let Some(v) = v.filter(|&v| v >= 3 && !tried[..n_tried].contains(&v)) else {
            continue;
        };
        tried[n_tried] = v;
        n_tried += 1;
        if coder.bit(&mut model.repeat[k][slot], s == v) {
            return usize::from(v);
        }
    }
    let lit = &mut model.literal[k];
    let v = s.wrapping_sub(3);
    let mut node = 1usize;
    for b in (0..8).rev() {
        let bit = coder.bit(&mut lit[node], v >> b & 1 == 1);
        node = node * 2 + usize::from(bit);
    }
    3 + (node - 256)
}

/// Codes the tiles' indices (each [`crate::TILE_BYTES`] long), in order; `seen` holds each
/// tile's footprint mask ([`crate::footprint`]).
pub(crate) fn encode(tiles: &[&[u8]], seen: &[Vec<u8>]) -> Vec<u8> {
    let mut model = Model::new();
    let mut enc = Encoder::new();
    for (index, seen) in tiles.iter().zip(seen) {
        for k in 0..CHANNELS {
            for j in 0..SIDE {
                for i in 0..SIDE {
                    let s = index[k * TILE_PLANE + j * SIDE + i];
                    code_index(&mut enc, &mut model, index, seen, (k, i, j), s);
                }
            }
        }
    }
    enc.finish()
}

/// Why a stream does not decode.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum DecodeError {
    /// Tile `tile` decodes `index` at `position`, outside its palette.
    OutsidePalette {
        tile: usize,
        position: usize,
        index: usize,
    },
    /// The indices need `needed` bytes; the stream has `len`.
    Length { needed: usize, len: usize },
}

/// Decodes `palettes.len()` tiles of indices from `stream` (`seen`: their footprint masks),
/// which must end where the indices' coding ends.
pub(crate) fn decode(
    stream: &[u8],
    palettes: &[usize],
    seen: &[Vec<u8>],
) -> Result<Vec<Box<[u8]>>, DecodeError> {
    let mut model = Model::new();
    let mut dec = Decoder::new(stream);
    let mut out = Vec::with_capacity(palettes.len());
    for (t, (&p, seen)) in palettes.iter().zip(seen).enumerate() {
        let mut index = vec![0u8; crate::TILE_BYTES].into_boxed_slice();
        for k in 0..CHANNELS {
            for j in 0..SIDE {
                for i in 0..SIDE {
                    let s = code_index(&mut dec, &mut model, &index, seen, (k, i, j), 0);
                    let n = k * TILE_PLANE + j * SIDE + i;
                    if s >= p {
                        return Err(DecodeError::OutsidePalette {
                            tile: t,
                            position: n,
                            index: s,
                        });
                    }
                    index[n] = s as u8;
                }
            }
        }
        out.push(index);
    }
    if dec.consumed() != stream.len() {
        return Err(DecodeError::Length {
            needed: dec.consumed(),
            len: stream.len(),
        });
    }
    Ok(out)
}
