//! A compact tile's palette indices ([`crate::CompactTile::index`]): every pixel's (what a
//! vehicle fuses, and formats 1 and 2 decode to), or the runs of those not 0 (what format 3
//! decodes to: its size, and the work of applying it, are those of what it lists).

use std::borrow::Cow;

use crate::TILE_BYTES;

/// `len` pixels from `start` (in [`crate::Tile::index`] order) holding palette index `index`
/// (not 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IndexRun {
    /// First position.
    pub start: u32,
    /// Pixels, at least 1.
    pub len: u32,
    /// Their palette index.
    pub index: u8,
}

/// A tile's palette indices, index 0 wherever nothing else is said.
#[derive(Clone)]
pub enum TileIndex {
    /// [`TILE_BYTES`] indices.
    Dense(Box<[u8]>),
    /// Maximal runs of indices other than 0, in increasing positions, none overlapping.
    Runs(Vec<IndexRun>),
}

impl TileIndex {
    /// Bytes it holds on the heap.
    pub fn heap_bytes(&self) -> usize {
        match self {
            Self::Dense(d) => d.len(),
            Self::Runs(r) => r.capacity() * std::mem::size_of::<IndexRun>(),
        }
    }

    /// Every index 0.
    pub fn zeros() -> Self {
        Self::Runs(Vec::new())
    }

    /// The indices as [`TILE_BYTES`] bytes.
    pub fn to_dense(&self) -> Cow<'_, [u8]> {
        match self {
            Self::Dense(d) => Cow::Borrowed(d),
            Self::Runs(runs) => {
                let mut d = vec![0u8; TILE_BYTES];
                for r in runs {
                    d[r.start as usize..(r.start + r.len) as usize].fill(r.index);
                }
                Cow::Owned(d)
            }
        }
    }

    /// The maximal runs of indices other than 0.
    pub fn to_runs(&self) -> Cow<'_, [IndexRun]> {
        match self {
            Self::Runs(r) => Cow::Borrowed(r),
            Self::Dense(d) => {
                let mut runs: Vec<IndexRun> = Vec::new();
                for (n, &s) in d.iter().enumerate() {
                    if s == 0 {
                        continue;
                    }
                    match runs.last_mut() {
                        Some(r) if r.index == s && (r.start + r.len) as usize == n => r.len += 1,
                        _ => runs.push(IndexRun {
                            start: n as u32,
                            len: 1,
                            index: s,
                        }),
                    }
                }
                Cow::Owned(runs)
            }
        }
    }

    /// The index at position `n`.
    pub fn get(&self, n: usize) -> u8 {
        match self {
            Self::Dense(d) => d[n],
            Self::Runs(runs) => {
                let at = runs.partition_point(|r| (r.start as usize) <= n);
                at.checked_sub(1)
                    .map(|i| runs[i])
                    .filter(|r| n < (r.start + r.len) as usize)
                    .map_or(0, |r| r.index)
            }
        }
    }

    /// The pixels whose index is not 0.
    pub fn listed(&self) -> usize {
        match self {
            Self::Dense(d) => d.iter().filter(|&&n| n != 0).count(),
            Self::Runs(runs) => runs.iter().map(|r| r.len as usize).sum(),
        }
    }
}

impl PartialEq for TileIndex {
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::Dense(a), Self::Dense(b)) => a == b,
            _ => self.to_runs() == other.to_runs(),
        }
    }
}

impl Eq for TileIndex {}

impl std::fmt::Debug for TileIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Dense(_) => f.write_str("Dense(..)"),
            Self::Runs(r) => write!(f, "Runs({} runs)", r.len()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_and_runs_say_the_same() {
        let mut d = vec![0u8; TILE_BYTES];
        d[3..7].fill(2);
        d[7] = 5;
        d[TILE_BYTES - 1] = 1;
        let dense = TileIndex::Dense(d.clone().into_boxed_slice());
        let runs = TileIndex::Runs(dense.to_runs().into_owned());
        assert_eq!(runs.to_runs().len(), 3);
        assert_eq!(dense, runs);
        assert_eq!(&runs.to_dense()[..], &d[..]);
        assert_eq!(runs.listed(), 6);
        for n in [0, 2, 3, 6, 7, 8, TILE_BYTES - 2, TILE_BYTES - 1] {
            assert_eq!(runs.get(n), d[n], "{n}");
        }
        assert_ne!(runs, TileIndex::zeros());
    }
}
