//! The outline of a union of polygons (road boundaries from drivable areas or road segments
//! and lanes). Each edge of every ring (exteriors and holes) is walked in `step_m` steps; a
//! step lies on the outline iff exactly one side of it (`side_m` off the edge) is inside the
//! union, so edges shared by two polygons, or inside another polygon, drop out. Runs of
//! outline steps become polylines.

/// Walking step along the edges, metres.
pub const OUTLINE_STEP_M: f64 = 0.1;
/// How far off an edge its two sides are tested, metres.
pub const OUTLINE_SIDE_M: f64 = 0.05;

/// A polygon with holes (rings need not repeat their first point).
#[derive(Debug, Clone, PartialEq)]
pub struct Area {
    /// Exterior ring.
    pub exterior: Vec<[f64; 2]>,
    /// Hole rings.
    pub holes: Vec<Vec<[f64; 2]>>,
    /// `(lo_x, hi_x, lo_y, hi_y)` of the exterior.
    bbox: (f64, f64, f64, f64),
}

impl Area {
    /// A polygon without holes.
    pub fn new(exterior: Vec<[f64; 2]>) -> Self {
        Self::with_holes(exterior, Vec::new())
    }

    /// A polygon with holes.
    pub fn with_holes(exterior: Vec<[f64; 2]>, holes: Vec<Vec<[f64; 2]>>) -> Self {
        let bbox = exterior.iter().fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), p| (a.min(p[0]), b.max(p[0]), c.min(p[1]), d.max(p[1])),
        );
        Self {
            exterior,
            holes,
            bbox,
        }
    }

    /// Whether `p` is inside (even-odd within the exterior, outside every hole).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        let (lo_x, hi_x, lo_y, hi_y) = self.bbox;
        p[0] >= lo_x
            && p[0] <= hi_x
            && p[1] >= lo_y
            && p[1] <= hi_y
            && inside(p, &self.exterior)
            && !self.holes.iter().any(|h| inside(p, h))
    }
}

/// Even-odd point-in-polygon.
pub fn inside(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut odd = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                odd = !odd;
            }
        }
    }
    odd
}

/// The outline of the union of `areas` as polylines (see the module docs).
pub fn union_outline(areas: &[Area], step_m: f64, side_m: f64) -> Vec<Vec<[f64; 2]>> {
    let in_union = |p: [f64; 2]| areas.iter().any(|a| a.contains(p));
    let mut out = Vec::new();
    for ring in areas
        .iter()
        .flat_map(|a| std::iter::once(&a.exterior).chain(a.holes.iter()))
    {
        let n = ring.len();
        let mut run: Vec<[f64; 2]> = Vec::new();
        for i in 0..n {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            if len == 0.0 {
                continue;
            }
            let (nx, ny) = (-dy / len * side_m, dx / len * side_m);
            let steps = (len / step_m).ceil().max(1.0) as usize;
            let at = |s: f64| [a[0] + s / steps as f64 * dx, a[1] + s / steps as f64 * dy];
            for s in 0..steps {
                let p = at(s as f64 + 0.5);
                let left = in_union([p[0] + nx, p[1] + ny]);
                let right = in_union([p[0] - nx, p[1] - ny]);
                if left != right {
                    if run.is_empty() {
                        run.push(at(s as f64));
                    }
                    run.push(at(s as f64 + 1.0));
                } else if run.len() >= 2 {
                    out.push(std::mem::take(&mut run));
                } else {
                    run.clear();
                }
            }
        }
        if run.len() >= 2 {
            out.push(run);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn length(outline: &[Vec<[f64; 2]>]) -> f64 {
        outline
            .iter()
            .flat_map(|l| l.windows(2))
            .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
            .sum()
    }

    fn square(x0: f64, y0: f64, side: f64) -> Vec<[f64; 2]> {
        vec![
            [x0, y0],
            [x0 + side, y0],
            [x0 + side, y0 + side],
            [x0, y0 + side],
        ]
    }

    #[test]
    fn the_outline_of_two_touching_squares_skips_the_shared_edge() {
        let outline = union_outline(
            &[
                Area::new(square(0.0, 0.0, 10.0)),
                Area::new(square(10.0, 0.0, 10.0)),
            ],
            0.1,
            0.05,
        );
        // The union is a 20 x 10 rectangle: perimeter 60 (the shared edge x = 10 is interior).
        assert!((length(&outline) - 60.0).abs() < 1e-6);
    }

    #[test]
    fn a_square_inside_another_adds_no_outline() {
        let outline = union_outline(
            &[
                Area::new(square(0.0, 0.0, 10.0)),
                Area::new(square(2.0, 2.0, 2.0)),
            ],
            0.1,
            0.05,
        );
        assert!((length(&outline) - 40.0).abs() < 1e-6);
    }

    #[test]
    fn a_hole_adds_its_ring_to_the_outline() {
        let holed = Area::with_holes(square(0.0, 0.0, 10.0), vec![square(2.0, 2.0, 2.0)]);
        assert!(!holed.contains([3.0, 3.0]) && holed.contains([5.0, 5.0]));
        let outline = union_outline(&[holed], 0.1, 0.05);
        assert!((length(&outline) - 48.0).abs() < 1e-6);
    }
}
