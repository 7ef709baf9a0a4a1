//! The rasterizer: vectorized elements in ego metres to a binary local raster `[3, 200, 100]`.
//!
//! Pixel `(k, r, c)` is 1 iff some element of class `k` has the pixel centre
//! `(x_r, y_c) = (30 - (r+0.5)*0.3, 15 - (c+0.5)*0.3)` within `half_width` of its polyline
//! (distance `<= half_width`, with 1e-9 m of slack so that centres exactly at the half width,
//! such as `y_c = 0.45` for a line along `y = 0`, count as the real-number rule says despite
//! rounding). A ped crossing is a closed polygon (last point joined to the first) and its
//! inside counts too (even-odd rule, so a self-overlapping outline has holes where it overlaps
//! twice). Elements that leave the window are clipped: only the pixels of the window are
//! evaluated. Consecutive repeated points are zero-length segments (they cover the disk of the
//! half width around the point). Elements with fewer than two points, non-finite coordinates
//! or coordinates beyond [`crate::MAX_EGO_COORD_M`] are an error, and then nothing is written.
//!
//! Cost: each segment visits only the rows its x extent (plus the half width) reaches and
//! computes, per row, the interval of columns it covers in closed form (see `draw_segment`),
//! so it does not depend on the stroke width and never tests pixels one by one.

use crate::grid::INV_RES;
use crate::{
    fast_floor, local_row_centre_x_m, CoreError, LocalRaster, MapElement, LOCAL_COLS,
    LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, LOCAL_ROWS,
};

/// The default half width, metres (a 0.9 m wide stroke: three pixels).
pub const DEFAULT_HALF_WIDTH_M: f64 = 0.45;
/// The largest half width accepted, metres (half the window's width).
pub const MAX_HALF_WIDTH_M: f64 = 15.0;
/// Slack on the distance test, metres: absorbs the rounding of pixel centres.
const TIE_EPS_M: f64 = 1e-9;
const PLANE: usize = LOCAL_ROWS * LOCAL_COLS;

/// Rasterizes `elements` with `half_width_m` into a new raster.
pub fn rasterize(elements: &[MapElement], half_width_m: f64) -> Result<LocalRaster, CoreError> {
    let mut out = LocalRaster::zeros();
    Rasterizer::new(half_width_m)?.rasterize_into(elements, &mut out)?;
    Ok(out)
}

/// A rasterizer with a fixed half width and reusable scratch space.
#[derive(Debug, Clone)]
pub struct Rasterizer {
    half_width_m: f64,
    crossings: Vec<f64>,
}

impl Rasterizer {
    /// A rasterizer drawing strokes of `half_width_m` (finite, in `(0, 15]`).
    pub fn new(half_width_m: f64) -> Result<Self, CoreError> {
        if !(half_width_m.is_finite() && half_width_m > 0.0 && half_width_m <= MAX_HALF_WIDTH_M) {
            return Err(CoreError::InvalidHalfWidth(half_width_m));
        }
        Ok(Self {
            half_width_m,
            crossings: Vec::new(),
        })
    }

    /// The half width, metres.
    pub fn half_width_m(&self) -> f64 {
        self.half_width_m
    }

    /// Rasterizes `elements` into `out` (cleared first). Every element is checked before
    /// anything is written: on error `out` is unchanged.
    pub fn rasterize_into(
        &mut self,
        elements: &[MapElement],
        out: &mut LocalRaster,
    ) -> Result<(), CoreError> {
        for (i, e) in elements.iter().enumerate() {
            e.validate().map_err(|err| match err {
                CoreError::InvalidElement { reason, .. } => CoreError::InvalidElement {
                    index: Some(i),
                    reason,
                },
                other => other,
            })?;
        }
        let values = out.values_mut();
        values.fill(0);
        for e in elements {
            let k = e.class.channel();
            let plane = &mut values[k * PLANE..(k + 1) * PLANE];
            self.draw(e, plane);
        }
        Ok(())
    }

    fn draw(&mut self, e: &MapElement, plane: &mut [u8]) {
        let pts = &e.points_ego_m;
        for w in pts.windows(2) {
            draw_segment(plane, w[0], w[1], self.half_width_m);
        }
        if e.class.is_closed() {
            draw_segment(plane, pts[pts.len() - 1], pts[0], self.half_width_m);
            if pts.len() >= 3 {
                fill_polygon(plane, pts, &mut self.crossings);
            }
        }
    }
}

/// Rows whose centre x lies in `[x_lo, x_hi]` (widened by 1e-6 rows against rounding),
/// clamped to the window; `None` when no row can be reached.
#[inline]
fn row_range(x_lo: f64, x_hi: f64) -> Option<(usize, usize)> {
    // x_r = 30 - (r + 0.5) * res  <=>  r = (30 - x_r) / res - 0.5
    let first = (LOCAL_HALF_LENGTH_M - x_hi) * INV_RES - 0.5;
    let last = (LOCAL_HALF_LENGTH_M - x_lo) * INV_RES - 0.5;
    exact_range(first - 1e-6, last + 1e-6, LOCAL_ROWS)
}

/// `[ceil(first), floor(last)]` clamped to `0..n`: the indices whose value lies in the range.
#[inline]
fn exact_range(first: f64, last: f64, n: usize) -> Option<(usize, usize)> {
    let top = n as f64 + 1.0;
    let first = -fast_floor(-first.clamp(-2.0, top));
    let last = fast_floor(last.clamp(-2.0, top));
    let (first, last) = (first.max(0), last.min(n as i64 - 1));
    (first <= last).then_some((first as usize, last as usize))
}

/// Narrows `[lo, hi]` to the `u` with `k * u` in `[a, b]`; false when nothing is left.
#[inline]
fn constrain(lo: &mut f64, hi: &mut f64, k: f64, inv_k: f64, a: f64, b: f64) -> bool {
    if k > 0.0 {
        *lo = lo.max(a * inv_k);
        *hi = hi.min(b * inv_k);
    } else if k < 0.0 {
        *lo = lo.max(b * inv_k);
        *hi = hi.min(a * inv_k);
    } else if !(a <= 0.0 && 0.0 <= b) {
        return false;
    }
    *lo <= *hi
}

/// Sets every pixel whose centre is within `hw` of the segment `a`-`b`.
///
/// The points within `lim` of a segment form a capsule: the band of points whose projection
/// falls on the segment and whose distance to its line is at most `lim`, plus a disk at each
/// end. A capsule is convex, so on each row (a line `x = x_r`) it is one interval of `y`, the
/// union of the three pieces' intervals, computed in closed form; the row's columns whose
/// centre lies in it are set. Rounding moves the interval's ends by ~1e-14 m, far inside the
/// 1e-9 m of slack, so the result is the per-pixel distance rule.
fn draw_segment(plane: &mut [u8], a: [f64; 2], b: [f64; 2], hw: f64) {
    let ([ax, ay], [bx, by]) = (a, b);
    let lim = hw + TIE_EPS_M;
    let lim2 = lim * lim;
    let Some((r0, r1)) = row_range(ax.min(bx) - lim, ax.max(bx) + lim) else {
        return;
    };
    let (dx, dy) = (bx - ax, by - ay);
    let len2 = dx * dx + dy * dy;
    let lim_len = lim * len2.sqrt();
    let inv_dx = if dx != 0.0 { 1.0 / dx } else { 0.0 };
    let inv_dy = if dy != 0.0 { 1.0 / dy } else { 0.0 };
    for r in r0..=r1 {
        let x = local_row_centre_x_m(r);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (ex, ey) in [(ax, ay), (bx, by)] {
            let d = x - ex;
            let h2 = lim2 - d * d;
            if h2 >= 0.0 {
                let h = h2.sqrt();
                lo = lo.min(ey - h);
                hi = hi.max(ey + h);
            }
        }
        if len2 > 0.0 {
            // With u = y - ay and e = x - ax: distance to the line |dx*u - dy*e| / len <= lim,
            // projection 0 <= dx*e + dy*u <= len2.
            let e = x - ax;
            let (mut ulo, mut uhi) = (f64::NEG_INFINITY, f64::INFINITY);
            if constrain(
                &mut ulo,
                &mut uhi,
                dx,
                inv_dx,
                dy * e - lim_len,
                dy * e + lim_len,
            ) && constrain(&mut ulo, &mut uhi, dy, inv_dy, -dx * e, len2 - dx * e)
            {
                lo = lo.min(ay + ulo);
                hi = hi.max(ay + uhi);
            }
        }
        if lo <= hi {
            set_centres_between(&mut plane[r * LOCAL_COLS..(r + 1) * LOCAL_COLS], lo, hi);
        }
    }
}

/// Sets the columns of `row` whose centre `y_c` lies in `[y_lo, y_hi]`.
#[inline]
fn set_centres_between(row: &mut [u8], y_lo: f64, y_hi: f64) {
    // y_c in [y_lo, y_hi]  <=>  c in [(15 - y_hi)/res - 0.5, (15 - y_lo)/res - 0.5]; the
    // reciprocal is off by an ulp, and the ends carry 1e-9 m (3e-9 columns) of slack.
    let first = (LOCAL_HALF_WIDTH_M - y_hi) * INV_RES - 0.5;
    let last = (LOCAL_HALF_WIDTH_M - y_lo) * INV_RES - 0.5;
    if let Some((c0, c1)) = exact_range(first, last, LOCAL_COLS) {
        // `|=` rather than `fill`: runs are a few bytes, shorter than a call to memset.
        for v in &mut row[c0..=c1] {
            *v |= 1;
        }
    }
}

/// Sets every pixel whose centre is inside the closed polygon `pts` (even-odd rule; an edge
/// crosses row `x` when exactly one of its ends has `x_end <= x`).
fn fill_polygon(plane: &mut [u8], pts: &[[f64; 2]], crossings: &mut Vec<f64>) {
    let (x_lo, x_hi) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[0]), hi.max(p[0]))
        });
    let Some((r0, r1)) = row_range(x_lo, x_hi) else {
        return;
    };
    for r in r0..=r1 {
        let x = local_row_centre_x_m(r);
        crossings.clear();
        for (i, a) in pts.iter().enumerate() {
            let b = pts[(i + 1) % pts.len()];
            if (a[0] <= x) != (b[0] <= x) {
                crossings.push(a[1] + (x - a[0]) * (b[1] - a[1]) / (b[0] - a[0]));
            }
        }
        crossings.sort_unstable_by(f64::total_cmp);
        let row = &mut plane[r * LOCAL_COLS..(r + 1) * LOCAL_COLS];
        for pair in crossings.chunks_exact(2) {
            set_centres_between(row, pair[0], pair[1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{local_col_centre_y_m, ElementClass};

    fn set_pixels(raster: &LocalRaster, k: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for r in 0..LOCAL_ROWS {
            for c in 0..LOCAL_COLS {
                if raster.get(k, r, c) == 1 {
                    out.push((r, c));
                }
            }
        }
        out
    }

    #[test]
    fn a_line_along_the_heading_covers_four_columns() {
        // y = 0 across the whole window and beyond: centres y_c = +-0.15, +-0.45 are within
        // 0.45 m, so columns 48..=51 on every row; nothing in the other channels.
        let e = MapElement::new(ElementClass::Divider, vec![[-40.0, 0.0], [40.0, 0.0]]);
        let raster = rasterize(&[e], DEFAULT_HALF_WIDTH_M).unwrap();
        let expected: Vec<(usize, usize)> = (0..200)
            .flat_map(|r| (48..=51).map(move |c| (r, c)))
            .collect();
        assert_eq!(set_pixels(&raster, 0), expected);
        assert!(set_pixels(&raster, 1).is_empty());
        assert!(set_pixels(&raster, 2).is_empty());
    }

    #[test]
    fn a_lateral_line_covers_rows_and_stops_at_its_ends() {
        // x = 10.05 (the centre of row 66), y from -3 to +3: rows 65..=67 (|dx| = 0, 0.3);
        // on row 66 the centres y_c = +-3.15 and +-3.45 are 0.15 and 0.45 m past the ends, so
        // columns 38..=61 (c = 40..=59 have y_c in [-3, 3]).
        let e = MapElement::new(ElementClass::Boundary, vec![[10.05, -3.0], [10.05, 3.0]]);
        let raster = rasterize(&[e], 0.45).unwrap();
        let px = set_pixels(&raster, 2);
        let rows: Vec<usize> = px.iter().map(|p| p.0).collect();
        assert_eq!(*rows.iter().min().unwrap(), 65);
        assert_eq!(*rows.iter().max().unwrap(), 67);
        let row66: Vec<usize> = px.iter().filter(|p| p.0 == 66).map(|p| p.1).collect();
        assert_eq!(row66, (38..=61).collect::<Vec<_>>());
        // rows 65/67 are 0.3 m away: +-3.15 is sqrt(0.15^2+0.3^2) = 0.335 from an end, in;
        // +-3.45 is sqrt(0.45^2+0.3^2) = 0.54, out
        let row65: Vec<usize> = px.iter().filter(|p| p.0 == 65).map(|p| p.1).collect();
        assert_eq!(row65, (39..=60).collect::<Vec<_>>());
    }

    #[test]
    fn a_diagonal_matches_the_distance_rule() {
        // y = x through the ego. A centre (x_r, y_c) is within 0.45 of the line iff
        // |x_r - y_c| / sqrt(2) <= 0.45. x_r - y_c = 15 - 0.3*(r - c), so the pixels with
        // 0.3*|r - c - 50| <= 0.45*sqrt(2) = 0.636, i.e. r - c in 48..=52. Inside the window
        // |y| < 15, far from the segment's ends at +-20 m, so no cap is involved.
        let e = MapElement::new(ElementClass::Divider, vec![[-20.0, -20.0], [20.0, 20.0]]);
        let raster = rasterize(&[e], 0.45).unwrap();
        for r in 0..LOCAL_ROWS {
            for c in 0..LOCAL_COLS {
                let d = r as i64 - c as i64 - 50;
                assert_eq!(raster.get(0, r, c) == 1, d.abs() <= 2, "pixel ({r}, {c})");
            }
        }
    }

    #[test]
    fn a_polygon_across_the_window_edge_is_filled_and_clipped() {
        // A crosswalk from x = 25 to x = 35 (past the front edge at 30), y from -5 to 5.
        // Inside: rows with x_r in [25, 30) -> r = 0..=16 (x_16 = 25.05); columns with y_c in
        // [-5, 5] -> c = 33..=66 (y_33 = 4.95, y_66 = -4.95). The outline adds what is within
        // 0.45 m of it: row 17 (x = 24.75, 0.25 away) but not row 18 (x = 24.45, 0.55 away).
        let e = MapElement::new(
            ElementClass::PedCrossing,
            vec![[25.0, -5.0], [35.0, -5.0], [35.0, 5.0], [25.0, 5.0]],
        );
        let raster = rasterize(&[e], 0.45).unwrap();
        for r in 0..LOCAL_ROWS {
            for c in 0..LOCAL_COLS {
                let (x, y) = (local_row_centre_x_m(r), local_col_centre_y_m(c));
                let dx = (25.0 - x).max(0.0);
                let dy = (y.abs() - 5.0).max(0.0);
                let want = (dx * dx + dy * dy).sqrt() <= 0.45 + 1e-9;
                assert_eq!(raster.get(1, r, c) == 1, want, "pixel ({r}, {c})");
            }
        }
        assert_eq!(raster.get(1, 0, 50), 1);
        assert_eq!(raster.get(1, 17, 50), 1);
        assert_eq!(raster.get(1, 18, 50), 0);
        assert_eq!(
            set_pixels(&raster, 0).len() + set_pixels(&raster, 2).len(),
            0
        );
    }

    #[test]
    fn an_element_outside_the_window_draws_nothing_and_bad_input_changes_nothing() {
        let far = MapElement::new(ElementClass::Divider, vec![[100.0, 0.0], [200.0, 0.0]]);
        assert!(set_pixels(&rasterize(&[far], 0.45).unwrap(), 0).is_empty());
        let mut out = LocalRaster::zeros();
        out.set(0, 0, 0, 1);
        let good = MapElement::new(ElementClass::Divider, vec![[0.0, 0.0], [1.0, 0.0]]);
        let bad = MapElement::new(ElementClass::Divider, vec![[0.0, f64::NAN], [1.0, 0.0]]);
        let err = Rasterizer::new(0.45)
            .unwrap()
            .rasterize_into(&[good, bad], &mut out)
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid map element 1: point 0: y is not finite (NaN)"
        );
        assert_eq!(out.get(0, 0, 0), 1, "an error leaves the output as it was");
        for hw in [0.0, -1.0, f64::NAN, 15.5] {
            assert!(matches!(
                Rasterizer::new(hw),
                Err(CoreError::InvalidHalfWidth(_))
            ));
        }
    }

    #[test]
    fn a_long_element_is_clipped_to_the_window() {
        let near = MapElement::new(ElementClass::Boundary, vec![[-40.0, 2.0], [40.0, -2.0]]);
        let far = MapElement::new(
            ElementClass::Boundary,
            vec![[-1000.0, 50.0], [1000.0, -50.0]],
        );
        assert_eq!(
            rasterize(&[near], 0.45).unwrap(),
            rasterize(&[far], 0.45).unwrap()
        );
        // A crossing larger than the window fills all of it.
        let huge = MapElement::new(
            ElementClass::PedCrossing,
            vec![
                [-500.0, -500.0],
                [500.0, -500.0],
                [500.0, 500.0],
                [-500.0, 500.0],
            ],
        );
        let raster = rasterize(&[huge], 0.45).unwrap();
        assert_eq!(set_pixels(&raster, 1).len(), 20_000);
    }

    #[test]
    fn repeated_points_are_a_disk() {
        let e = MapElement::new(ElementClass::Divider, vec![[0.15, 0.15], [0.15, 0.15]]);
        let raster = rasterize(&[e], 0.3).unwrap();
        // centre (0.15, 0.15) is pixel (r, c) = (99, 49); its 4-neighbours are 0.3 m away
        let px = set_pixels(&raster, 0);
        assert_eq!(px, vec![(98, 49), (99, 48), (99, 49), (99, 50), (100, 49)]);
    }
}
