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
//!
//! Format 3 codes only the listed pixels (index not 0), as maximal runs, each predicted from
//! the run above it ([`code_run`]), its index with the same models less the first decision:
//! the decoder's work is per run, not per pixel.

use crate::rangecode::{BitCoder, BitModel, Decoder, Encoder};
use crate::tile_index::IndexRun;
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
        Self::from_decision(0)
    }

    /// The models of the decisions from `first` on (the others are never coded: format 3's
    /// first decision, `s != 0`, is known), each `CHANNELS * CONTEXTS` long, zeroed per update.
    fn from_decision(first: usize) -> Self {
        Self {
            tree: std::array::from_fn(|d| {
                let len = if d < first { 0 } else { CHANNELS * CONTEXTS };
                vec![BitModel::default(); len]
            }),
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
    at: (usize, usize, usize),
    s: u8,
) -> usize {
    code_index_from(coder, model, index, seen, at, s, 0)
}

/// [`code_index`] from decision `first` on (`s` at least `first`).
#[inline]
fn code_index_from<B: BitCoder>(
    coder: &mut B,
    model: &mut Model,
    index: &[u8],
    seen: &[u8],
    (k, i, j): (usize, usize, usize),
    s: u8,
    first: usize,
) -> usize {
    let c = contexts(index, seen, k, i, j);
    for (d, c) in c.into_iter().enumerate().skip(first) {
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
    /// Format 3: tile `tile`'s listed positions run past its end.
    OutsideTile { tile: usize },
    /// Format 3: tile `tile`'s runs do not add up to its count of listed pixels.
    Listed { tile: usize },
    /// Format 3: tile `tile`'s run at `position` goes on from the one before with its index.
    NotMaximal { tile: usize, position: usize },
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

/// Largest bit length of a gap or run length plus one in format 3 (a tile has
/// [`crate::TILE_BYTES`] < 2^18 positions).
const GAP_BITS: usize = 18;

/// The adaptive state of format 3: format 2's index models (less the first decision, every
/// listed pixel being at least 1), and the Exp-Golomb models of the gaps and of the runs.
struct ListedModel {
    index: Model,
    gap: ExpGolomb,
    run: ExpGolomb,
    /// A run's start as the run above predicts it.
    start: Prediction,
    /// A run's end as the run above predicts it (coded as its length).
    len: Prediction,
}

/// A value coded against a prediction: whether it is the prediction (per the tile's last
/// answer), else whether within 2 of it, then whether below it and whether by 2.
#[derive(Default)]
struct Prediction {
    hit: [BitModel; 2],
    near: [BitModel; 3],
}

impl Prediction {
    /// Codes or reads `value` against `predicted` (`last_hit`: the tile's last answer, updated);
    /// `None` when it is neither (the caller codes it in full). A value below 0 reads as
    /// `usize::MAX`, which the caller refuses.
    #[inline]
    fn code<B: BitCoder>(
        &mut self,
        coder: &mut B,
        last_hit: &mut bool,
        value: usize,
        predicted: usize,
    ) -> Option<usize> {
        let hit = coder.bit(&mut self.hit[usize::from(*last_hit)], value == predicted);
        *last_hit = hit;
        if hit {
            return Some(predicted);
        }
        let d = value as isize - predicted as isize;
        if !coder.bit(&mut self.near[0], (1..=2).contains(&d.abs())) {
            return None;
        }
        let below = coder.bit(&mut self.near[1], d < 0);
        let by = 1 + usize::from(coder.bit(&mut self.near[2], d.abs() == 2));
        Some(if below {
            predicted.checked_sub(by).unwrap_or(usize::MAX)
        } else {
            predicted + by
        })
    }
}

/// An adaptive Exp-Golomb code of a count: its bit length in unary (per context and bit),
/// then its bits below the leading one (per length and bit).
struct ExpGolomb {
    length: Vec<BitModel>,
    mantissa: Vec<BitModel>,
}

/// Contexts of an [`ExpGolomb`] code's length.
const LENGTH_CONTEXTS: usize = 2 * (GAP_BITS + 1);

impl ExpGolomb {
    fn new() -> Self {
        Self {
            length: vec![BitModel::default(); LENGTH_CONTEXTS * (GAP_BITS + 1)],
            mantissa: vec![BitModel::default(); (GAP_BITS + 1) * GAP_BITS],
        }
    }

    /// Codes or reads `g` (at most `2^GAP_BITS - 2`) under length context `ctx` (below
    /// [`LENGTH_CONTEXTS`]); returns it and its bit length.
    #[inline]
    fn code<B: BitCoder>(&mut self, coder: &mut B, ctx: usize, g: usize) -> (usize, usize) {
        let v = g + 1;
        let len = (usize::BITS - 1 - v.leading_zeros()) as usize;
        let mut e = 0usize;
        while e < GAP_BITS {
            if !coder.bit(&mut self.length[ctx * (GAP_BITS + 1) + e], e < len) {
                break;
            }
            e += 1;
        }
        let mut out = 1usize;
        for b in (0..e).rev() {
            let bit = coder.bit(&mut self.mantissa[e * GAP_BITS + b], v >> b & 1 == 1);
            out = out << 1 | usize::from(bit);
        }
        (out - 1, e)
    }
}

impl ListedModel {
    fn new() -> Self {
        Self {
            index: Model::from_decision(1),
            gap: ExpGolomb::new(),
            run: ExpGolomb::new(),
            start: Prediction::default(),
            len: Prediction::default(),
        }
    }
}

/// One tile's coding so far: the position after its last run, the previous gap's and run
/// length's bit lengths, its runs `(start, length)`, the first of them that could lie above
/// what comes next, and the previous run's answers to the predictions.
#[derive(Default)]
struct Cursor {
    next: usize,
    gap_len: usize,
    run_len: usize,
    runs: Vec<(usize, usize)>,
    above: usize,
    start_hit: bool,
    len_hit: bool,
}

impl Cursor {
    /// The run above what comes next: the first run of the tile so far that ends more than a
    /// row before `next` does not; with the start it predicts (its start a row on, or `next`
    /// when that is before) and the end it predicts (its end a row on).
    fn above(&mut self) -> Option<(usize, usize)> {
        while self
            .runs
            .get(self.above)
            .is_some_and(|&(start, len)| start + len + SIDE <= self.next)
        {
            self.above += 1;
        }
        self.runs
            .get(self.above)
            .map(|&(start, len)| ((start + SIDE).max(self.next), start + len + SIDE))
    }
}

/// Codes or reads one run of listed pixels (DESIGN.md "Compact uploads", format 3): its start
/// as the run above predicts it, within 2 of that, or as the gap from `cursor.next` (its
/// length's context the last gap's length and whether the pixel north of `next` is listed);
/// its index (at least 1, format 2's coding without its first decision, at the run's start);
/// its end as the run above predicts it, within 2 of that, or its length less one (context:
/// the last coded length's). Returns `(start, index, length)`; a decoded start may lie before
/// `next` and a start or length be `usize::MAX`, which the caller refuses.
#[inline]
fn code_run<B: BitCoder>(
    coder: &mut B,
    model: &mut ListedModel,
    index: &[u8],
    cursor: &mut Cursor,
    (g, s, r): (usize, u8, usize),
) -> (usize, usize, usize) {
    let next = cursor.next;
    let above = cursor.above();
    let want = next + g;
    let start = above.and_then(|(c, _)| model.start.code(coder, &mut cursor.start_hit, want, c));
    let start = match start {
        Some(start) => start,
        None => {
            let north = next % TILE_PLANE >= SIDE && next < index.len() && index[next - SIDE] != 0;
            let (g, gap_len) = model.gap.code(
                coder,
                usize::from(north) * (GAP_BITS + 1) + cursor.gap_len,
                g,
            );
            cursor.gap_len = gap_len;
            next + g
        }
    };
    let s = if start < index.len() {
        let (k, j, i) = (start / TILE_PLANE, start % TILE_PLANE / SIDE, start % SIDE);
        code_index_from(
            coder,
            &mut model.index,
            index,
            &NO_FOOTPRINT,
            (k, i, j),
            s,
            1,
        )
    } else {
        0
    };
    let len = above
        .and_then(|(_, end)| end.checked_sub(start))
        .filter(|&l| l > 0)
        .and_then(|predicted| model.len.code(coder, &mut cursor.len_hit, r, predicted));
    let len = match len {
        Some(len) => len,
        None => {
            let (r, run_len) = model.run.code(coder, cursor.run_len, r.saturating_sub(1));
            cursor.run_len = run_len;
            r + 1
        }
    };
    (start, s, len)
}

/// The footprint mask format 3 codes under: none (its first decision is never coded).
static NO_FOOTPRINT: [u8; TILE_PLANE] = [0; TILE_PLANE];

/// Codes format 3's listed pixels: for each tile in order, its runs of equal indices other
/// than 0 (in the tile layout's order), each as its start, index and length ([`code_run`]).
/// Returns the coded stream and each tile's counts of runs and of listed pixels.
pub(crate) fn encode_listed(tiles: &[&[u8]]) -> (Vec<u8>, Vec<(u32, u32)>) {
    let mut model = ListedModel::new();
    let mut enc = Encoder::new();
    let mut counts = Vec::with_capacity(tiles.len());
    for index in tiles {
        let mut cursor = Cursor::default();
        let (mut runs, mut listed) = (0u32, 0u32);
        let mut n = 0usize;
        while n < index.len() {
            let s = index[n];
            if s == 0 {
                n += 1;
                continue;
            }
            let r = index[n..].iter().take_while(|&&x| x == s).count();
            let g = n - cursor.next;
            code_run(&mut enc, &mut model, index, &mut cursor, (g, s, r));
            cursor.runs.push((n, r));
            cursor.next = n + r;
            runs += 1;
            listed += r as u32;
            n += r;
        }
        counts.push((runs, listed));
    }
    (enc.finish(), counts)
}

thread_local! {
    /// The indices decoded so far of the tile being decoded (the contexts read them), all 0
    /// between decodes: each tile's runs are cleared after it, so no tile is zeroed whole.
    static SCRATCH: std::cell::RefCell<Vec<u8>> =
        std::cell::RefCell::new(vec![0u8; crate::TILE_BYTES]);
}

/// Decodes format 3's listed pixels of `palettes.len()` tiles from `stream` (`counts`: each
/// tile's runs and listed pixels, bounded by the caller), which must end where their coding
/// ends; every other index is 0. The work is one run's decoding per run and a byte written
/// and cleared per listed pixel.
pub(crate) fn decode_listed(
    stream: &[u8],
    palettes: &[usize],
    counts: &[(u32, u32)],
) -> Result<Vec<Vec<IndexRun>>, DecodeError> {
    SCRATCH.with(|scratch| {
        let mut scratch = scratch.borrow_mut();
        let mut out: Vec<Vec<IndexRun>> = Vec::with_capacity(palettes.len());
        let decoded = decode_listed_into(stream, palettes, counts, &mut scratch, &mut out);
        // Clear what the tiles wrote (also after an error), for the next decode.
        for r in out.iter().flatten() {
            scratch[r.start as usize..(r.start + r.len) as usize].fill(0);
        }
        decoded.map(|()| out)
    })
}

fn decode_listed_into(
    stream: &[u8],
    palettes: &[usize],
    counts: &[(u32, u32)],
    index: &mut [u8],
    out: &mut Vec<Vec<IndexRun>>,
) -> Result<(), DecodeError> {
    let mut model = ListedModel::new();
    let mut dec = Decoder::new(stream);
    for (t, (&p, &(runs, listed))) in palettes.iter().zip(counts).enumerate() {
        if let Some(previous) = out.last() {
            for r in previous {
                index[r.start as usize..(r.start + r.len) as usize].fill(0);
            }
        }
        out.push(Vec::with_capacity(runs as usize));
        let mut cursor = Cursor::default();
        let (mut filled, mut last) = (0usize, 0usize);
        for _ in 0..runs {
            let at = cursor.next;
            let (start, s, r) = code_run(&mut dec, &mut model, index, &mut cursor, (0, 0, 0));
            // Runs are maximal: one that goes on where the last ended has another index.
            // A run starts at or after the end of the one before (a prediction may point
            // before it).
            if start < at {
                return Err(DecodeError::OutsideTile { tile: t });
            }
            if filled > 0 && start == at && s == last {
                return Err(DecodeError::NotMaximal {
                    tile: t,
                    position: start,
                });
            }
            last = s;
            let end = start.checked_add(r).filter(|&e| r > 0 && e <= index.len());
            let Some(end) = end else {
                return Err(DecodeError::OutsideTile { tile: t });
            };
            if s >= p {
                return Err(DecodeError::OutsidePalette {
                    tile: t,
                    position: start,
                    index: s,
                });
            }
            filled += r;
            if filled > listed as usize {
                return Err(DecodeError::Listed { tile: t });
            }
            index[start..end].fill(s as u8);
            if let Some(runs) = out.last_mut() {
                runs.push(IndexRun {
                    start: start as u32,
                    len: r as u32,
                    index: s as u8,
                });
            }
            cursor.runs.push((start, r));
            cursor.next = end;
        }
        if filled != listed as usize {
            return Err(DecodeError::Listed { tile: t });
        }
    }
    if dec.consumed() != stream.len() {
        return Err(DecodeError::Length {
            needed: dec.consumed(),
            len: stream.len(),
        });
    }
    Ok(())
}
