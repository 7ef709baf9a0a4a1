//! The query-initialization prior of HRMapNet: the local map downsampled to 0.6 m
//! (`[3, 100, 50]`, taking every second row and column, rows and columns 0, 2, 4, ... as the
//! official implementation's `[::2, ::2]` does), and its valid cells (any channel set) as
//! flattened indices `r * 50 + c` with their 3 channel values, padded to a fixed length with a
//! mask because an ONNX graph needs static shapes.
//!
//! The 0.6 m grid has exactly 5,000 cells, so the default capacity (5,000, the model
//! contract's K) never truncates. With a smaller capacity and more valid cells than it holds,
//! the cells kept are spread evenly over the valid ones in row-major order (valid cell number
//! `floor(i * total / capacity)` for `i` in `0..capacity`): deterministic, and not biased to
//! the front of the window as taking the first ones would be.

use crate::{CoreError, LocalRaster, CHANNELS, LOCAL_COLS, LOCAL_ROWS, RES_M};

/// Rows of the 0.6 m grid.
pub const QUERY_ROWS: usize = LOCAL_ROWS / 2;
/// Columns of the 0.6 m grid.
pub const QUERY_COLS: usize = LOCAL_COLS / 2;
/// Cells of the 0.6 m grid, and the default capacity (the contract's K).
pub const QUERY_CELLS: usize = QUERY_ROWS * QUERY_COLS;
/// Cell size of the downsampled grid, metres.
pub const QUERY_RES_M: f64 = 2.0 * RES_M;
/// Index written where a slot is padding.
pub const PAD_CELL: i64 = -1;

const QUERY_PLANE: usize = QUERY_CELLS;
const LOCAL_PLANE: usize = LOCAL_ROWS * LOCAL_COLS;

/// The query prior of one frame, with buffers reused from frame to frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueryPrior {
    capacity: usize,
    map: Vec<u8>,
    cells: Vec<i64>,
    labels: Vec<u8>,
    mask: Vec<bool>,
    kept: usize,
    total_valid: usize,
    scratch: Vec<u16>,
}

impl QueryPrior {
    /// An empty prior (no valid cell) holding up to `capacity` cells (`1..=5000`).
    pub fn new(capacity: usize) -> Result<Self, CoreError> {
        if capacity == 0 || capacity > QUERY_CELLS {
            return Err(CoreError::InvalidCapacity(capacity));
        }
        Ok(Self {
            capacity,
            map: vec![0; CHANNELS * QUERY_PLANE],
            cells: vec![PAD_CELL; capacity],
            labels: vec![0; capacity * CHANNELS],
            mask: vec![false; capacity],
            kept: 0,
            total_valid: 0,
            scratch: Vec::with_capacity(QUERY_CELLS),
        })
    }

    /// The prior of a thresholded local map with `capacity` slots.
    pub fn from_local(local: &LocalRaster, capacity: usize) -> Result<Self, CoreError> {
        let mut q = Self::new(capacity)?;
        q.update(local);
        Ok(q)
    }

    /// Recomputes the prior from a thresholded local map `[3, 200, 100]` of 0/1.
    pub fn update(&mut self, local: &LocalRaster) {
        let src = local.as_slice();
        for k in 0..CHANNELS {
            let plane = &src[k * LOCAL_PLANE..(k + 1) * LOCAL_PLANE];
            let out = &mut self.map[k * QUERY_PLANE..(k + 1) * QUERY_PLANE];
            for (r, out_row) in out.chunks_exact_mut(QUERY_COLS).enumerate() {
                let row = &plane[2 * r * LOCAL_COLS..(2 * r + 1) * LOCAL_COLS];
                for (o, pair) in out_row.iter_mut().zip(row.chunks_exact(2)) {
                    *o = pair[0];
                }
            }
        }
        self.scratch.clear();
        let (m0, rest) = self.map.split_at(QUERY_PLANE);
        let (m1, m2) = rest.split_at(QUERY_PLANE);
        for (i, ((a, b), c)) in m0.iter().zip(m1).zip(m2).enumerate() {
            if a | b | c != 0 {
                self.scratch.push(i as u16);
            }
        }
        self.total_valid = self.scratch.len();
        self.kept = self.total_valid.min(self.capacity);
        for slot in 0..self.capacity {
            if slot < self.kept {
                // Spread evenly when truncating; the identity when everything fits.
                let pick = slot * self.total_valid / self.kept.max(1);
                let cell = usize::from(self.scratch[pick]);
                self.cells[slot] = cell as i64;
                for k in 0..CHANNELS {
                    self.labels[slot * CHANNELS + k] = self.map[k * QUERY_PLANE + cell];
                }
                self.mask[slot] = true;
            } else {
                self.cells[slot] = PAD_CELL;
                self.labels[slot * CHANNELS..(slot + 1) * CHANNELS].fill(0);
                self.mask[slot] = false;
            }
        }
    }

    /// Slots (the fixed length of `cells`, `labels`, `mask`).
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The downsampled map `[3, 100, 50]` of 0/1.
    pub fn map(&self) -> &[u8] {
        &self.map
    }

    /// Cell indices `r * 50 + c`, then [`PAD_CELL`] in the padding.
    pub fn cells(&self) -> &[i64] {
        &self.cells
    }

    /// Channel values `[capacity, 3]` of each kept cell (0 in the padding).
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    /// True for kept cells, false for padding.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }

    /// Cells kept (at most the capacity).
    pub fn kept(&self) -> usize {
        self.kept
    }

    /// Valid cells in the grid before truncation to the capacity.
    pub fn total_valid(&self) -> usize {
        self.total_valid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_takes_even_rows_and_columns() {
        let mut local = LocalRaster::zeros();
        local.set(0, 2, 4, 1); // -> (1, 2)
        local.set(1, 3, 4, 1); // odd row: dropped
        local.set(2, 198, 99, 1); // odd column: dropped
        local.set(2, 198, 98, 1); // -> (99, 49)
        let q = QueryPrior::from_local(&local, QUERY_CELLS).unwrap();
        let ones: Vec<usize> = (0..q.map().len()).filter(|&i| q.map()[i] == 1).collect();
        assert_eq!(ones, vec![QUERY_COLS + 2, 2 * QUERY_PLANE + 99 * 50 + 49]);
        assert_eq!(q.kept(), 2);
        assert_eq!(&q.cells()[..3], &[52, 4999, PAD_CELL]);
        assert_eq!(&q.labels()[..6], &[1, 0, 0, 0, 0, 1]);
        assert_eq!(&q.mask()[..3], &[true, true, false]);
        assert!(q.cells()[2..].iter().all(|&c| c == PAD_CELL));
        assert!(q.labels()[6..].iter().all(|&v| v == 0));
    }

    #[test]
    fn a_cell_valid_in_several_channels_is_listed_once_with_all_values() {
        let mut local = LocalRaster::zeros();
        local.set(0, 10, 20, 1);
        local.set(2, 10, 20, 1);
        let q = QueryPrior::from_local(&local, QUERY_CELLS).unwrap();
        assert_eq!(q.kept(), 1);
        assert_eq!(q.cells()[0], 5 * 50 + 10);
        assert_eq!(&q.labels()[..3], &[1, 0, 1]);
    }

    #[test]
    fn a_full_grid_fills_every_slot_and_truncation_spreads_evenly() {
        let local = LocalRaster::from_values(vec![1; crate::LOCAL_LEN]).unwrap();
        let q = QueryPrior::from_local(&local, QUERY_CELLS).unwrap();
        assert_eq!((q.kept(), q.total_valid()), (5000, 5000));
        assert!(q.mask().iter().all(|&m| m));
        assert_eq!(q.cells(), (0..5000).collect::<Vec<i64>>().as_slice());

        // More valid cells (5,000) than slots (1,000): every fifth cell.
        let q = QueryPrior::from_local(&local, 1000).unwrap();
        assert_eq!((q.kept(), q.total_valid()), (1000, 5000));
        assert_eq!(
            q.cells(),
            (0..1000).map(|i| i * 5).collect::<Vec<i64>>().as_slice()
        );
        // 3 valid cells, 2 slots: cells 0 and 1 of the three (floor(i * 3 / 2) = 0, 1)
        let mut local = LocalRaster::zeros();
        for c in [0, 10, 20] {
            local.set(1, 0, 2 * c, 1);
        }
        let q = QueryPrior::from_local(&local, 2).unwrap();
        assert_eq!(q.cells(), &[0, 10]);
    }

    #[test]
    fn capacity_is_checked_and_reuse_clears_old_cells() {
        assert_eq!(QueryPrior::new(0), Err(CoreError::InvalidCapacity(0)));
        assert_eq!(QueryPrior::new(5001), Err(CoreError::InvalidCapacity(5001)));
        let local = LocalRaster::from_values(vec![1; crate::LOCAL_LEN]).unwrap();
        let mut q = QueryPrior::from_local(&local, QUERY_CELLS).unwrap();
        q.update(&LocalRaster::zeros());
        assert_eq!(q, QueryPrior::new(QUERY_CELLS).unwrap());
    }
}
