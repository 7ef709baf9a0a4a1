//! The scene's spatial index: a uniform grid over the map plane whose cells list the items
//! (line segments, crossings, drivable-area edges) whose bounding boxes touch them, stored
//! compactly (one offsets array and one ids array per kind).

/// A uniform grid over a rectangle of the map plane.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Lower-left corner, map metres.
    pub x0_m: f64,
    /// Lower-left corner, map metres.
    pub y0_m: f64,
    /// Cell side, metres.
    pub cell_m: f64,
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
}

/// An axis-aligned box: `[x_min, y_min, x_max, y_max]`, metres.
pub type Bbox = [f64; 4];

/// The bounding box of points, grown by `margin_m`.
pub fn bbox_of(points: &[[f64; 2]], margin_m: f64) -> Bbox {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in points {
        b[0] = b[0].min(p[0]);
        b[1] = b[1].min(p[1]);
        b[2] = b[2].max(p[0]);
        b[3] = b[3].max(p[1]);
    }
    [
        b[0] - margin_m,
        b[1] - margin_m,
        b[2] + margin_m,
        b[3] + margin_m,
    ]
}

impl Grid {
    /// A grid covering `bbox` with cells of `cell_m` (grown until it has at most
    /// `max_cells`).
    pub fn covering(bbox: Bbox, mut cell_m: f64, max_cells: usize) -> Self {
        let (w, h) = ((bbox[2] - bbox[0]).max(1.0), (bbox[3] - bbox[1]).max(1.0));
        while (w / cell_m).ceil() * (h / cell_m).ceil() > max_cells as f64 {
            cell_m *= 2.0;
        }
        Self {
            x0_m: bbox[0],
            y0_m: bbox[1],
            cell_m,
            nx: (w / cell_m).ceil() as usize,
            ny: (h / cell_m).ceil() as usize,
        }
    }

    /// The cell holding a point, if the grid covers it.
    #[inline]
    pub fn cell_of(&self, x_m: f64, y_m: f64) -> Option<usize> {
        let i = ((x_m - self.x0_m) / self.cell_m).floor();
        let j = ((y_m - self.y0_m) / self.cell_m).floor();
        (i >= 0.0 && j >= 0.0 && i < self.nx as f64 && j < self.ny as f64)
            .then(|| j as usize * self.nx + i as usize)
    }

    /// The centre of a cell, map metres.
    pub fn centre(&self, cell: usize) -> [f64; 2] {
        let (i, j) = (cell % self.nx, cell / self.nx);
        [
            self.x0_m + (i as f64 + 0.5) * self.cell_m,
            self.y0_m + (j as f64 + 0.5) * self.cell_m,
        ]
    }

    /// The column and row ranges of the cells a box touches (empty where it misses).
    pub fn span(&self, b: Bbox) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let clamp = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
        let i0 = clamp(((b[0] - self.x0_m) / self.cell_m).floor(), self.nx);
        let i1 = clamp(((b[2] - self.x0_m) / self.cell_m).floor() + 1.0, self.nx);
        let j0 = clamp(((b[1] - self.y0_m) / self.cell_m).floor(), self.ny);
        let j1 = clamp(((b[3] - self.y0_m) / self.cell_m).floor() + 1.0, self.ny);
        (i0..i1, j0..j1)
    }

    /// Cells.
    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    /// Whether the grid has no cell.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Per cell, the ids of the items touching it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Buckets {
    offsets: Vec<u32>,
    ids: Vec<u32>,
}

impl Buckets {
    /// Buckets of items given by their bounding boxes (item `k` has id `k`).
    pub fn build(grid: &Grid, boxes: &[Bbox]) -> Self {
        let mut counts = vec![0u32; grid.len() + 1];
        for b in boxes {
            let (is, js) = grid.span(*b);
            for j in js {
                for i in is.clone() {
                    counts[j * grid.nx + i + 1] += 1;
                }
            }
        }
        for k in 1..counts.len() {
            counts[k] += counts[k - 1];
        }
        let mut fill = counts.clone();
        let mut ids = vec![0u32; counts[grid.len()] as usize];
        for (id, b) in boxes.iter().enumerate() {
            let (is, js) = grid.span(*b);
            for j in js {
                for i in is.clone() {
                    let c = j * grid.nx + i;
                    ids[fill[c] as usize] = id as u32;
                    fill[c] += 1;
                }
            }
        }
        Self {
            offsets: counts,
            ids,
        }
    }

    /// The ids in a cell.
    #[inline]
    pub fn get(&self, cell: usize) -> &[u32] {
        &self.ids[self.offsets[cell] as usize..self.offsets[cell + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_land_in_the_cells_they_touch() {
        let grid = Grid::covering([0.0, 0.0, 40.0, 20.0], 4.0, 1_000_000);
        assert_eq!((grid.nx, grid.ny), (10, 5));
        let b = Buckets::build(&grid, &[[1.0, 1.0, 2.0, 2.0], [3.0, 3.0, 9.0, 5.0]]);
        assert_eq!(b.get(grid.cell_of(1.5, 1.5).unwrap()), &[0, 1]);
        assert_eq!(b.get(grid.cell_of(8.5, 4.5).unwrap()), &[1]);
        assert!(b.get(grid.cell_of(30.0, 10.0).unwrap()).is_empty());
        assert_eq!(grid.cell_of(-0.1, 1.0), None);
        let coarse = Grid::covering([0.0, 0.0, 4000.0, 4000.0], 4.0, 10_000);
        assert!(coarse.len() <= 10_000 && coarse.cell_m > 4.0);
    }
}
