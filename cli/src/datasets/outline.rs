//! The outline of a union of polygons (road boundaries from drivable areas or road segments
//! and lanes): the polygons are oriented (exteriors counter-clockwise, holes clockwise) and
//! united by `geo`'s polygon booleans (`unary_union`, as shapely's `unary_union` does for the
//! training ground truth in `model/`); every ring of the union, exteriors and holes, is one
//! closed polyline. Edges shared by two polygons, or inside another polygon, are not in it.

use geo::orient::{Direction, Orient};
use geo::{unary_union, Coord, LineString, Polygon};

/// A polygon with holes (rings need not repeat their first point).
#[derive(Debug, Clone, PartialEq)]
pub struct Area {
    /// Exterior ring.
    pub exterior: Vec<[f64; 2]>,
    /// Hole rings.
    pub holes: Vec<Vec<[f64; 2]>>,
}

impl Area {
    /// A polygon without holes.
    pub fn new(exterior: Vec<[f64; 2]>) -> Self {
        Self::with_holes(exterior, Vec::new())
    }

    /// A polygon with holes.
    pub fn with_holes(exterior: Vec<[f64; 2]>, holes: Vec<Vec<[f64; 2]>>) -> Self {
        Self { exterior, holes }
    }

    /// As a `geo` polygon, oriented: exterior counter-clockwise, holes clockwise.
    fn to_geo(&self) -> Polygon<f64> {
        let ring = |points: &[[f64; 2]]| {
            LineString::new(points.iter().map(|p| Coord { x: p[0], y: p[1] }).collect())
        };
        Polygon::new(
            ring(&self.exterior),
            self.holes.iter().map(|h| ring(h)).collect(),
        )
        .orient(Direction::Default)
    }
}

/// The polygons of the union of `areas` (those of under three points left out).
fn union(areas: &[Area]) -> Vec<Polygon<f64>> {
    let polygons: Vec<Polygon<f64>> = areas
        .iter()
        .filter(|a| a.exterior.len() >= 3)
        .map(Area::to_geo)
        .collect();
    if polygons.is_empty() {
        return Vec::new();
    }
    unary_union(&polygons).0
}

/// The outline of the union of `areas`: every ring of the union (exteriors counter-clockwise,
/// then that polygon's holes clockwise) as a closed polyline, its first point repeated last.
/// Rings with fewer than three points are left out.
pub fn union_outline(areas: &[Area]) -> Vec<Vec<[f64; 2]>> {
    union(areas)
        .iter()
        .flat_map(|p| std::iter::once(p.exterior()).chain(p.interiors()))
        .filter(|ring| ring.0.len() >= 4)
        .map(|ring| ring.0.iter().map(|c| [c.x, c.y]).collect())
        .collect()
}

/// The exterior ring of each polygon of the union of `areas` (counter-clockwise, its first
/// point not repeated): overlapping crossings as one, as MapTR's ground truth unites them.
pub fn union_exteriors(areas: &[Area]) -> Vec<Vec<[f64; 2]>> {
    union(areas)
        .iter()
        .map(|p| p.exterior())
        .filter(|ring| ring.0.len() >= 4)
        .map(|ring| {
            ring.0[..ring.0.len() - 1]
                .iter()
                .map(|c| [c.x, c.y])
                .collect()
        })
        .collect()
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
    fn overlapping_areas_have_one_exterior_and_apart_ones_their_own() {
        let rings = union_exteriors(&[
            Area::new(square(0.0, 0.0, 10.0)),
            Area::new(square(5.0, 5.0, 10.0)),
            Area::new(square(50.0, 0.0, 2.0)),
        ]);
        assert_eq!(rings.len(), 2, "{rings:?}");
        let lengths: Vec<usize> = rings.iter().map(Vec::len).collect();
        assert!(lengths.contains(&8) && lengths.contains(&4), "{lengths:?}");
        for r in &rings {
            assert_ne!(r.first(), r.last(), "not repeated");
        }
    }

    #[test]
    fn the_outline_of_two_touching_squares_skips_the_shared_edge() {
        // One clockwise, one counter-clockwise: orientation does not matter.
        let mut cw = square(10.0, 0.0, 10.0);
        cw.reverse();
        let outline = union_outline(&[Area::new(square(0.0, 0.0, 10.0)), Area::new(cw)]);
        // The union is a 20 x 10 rectangle: perimeter 60 (the shared edge x = 10 is interior).
        assert_eq!(outline.len(), 1);
        assert!((length(&outline) - 60.0).abs() < 1e-6);
        assert_eq!(outline[0].first(), outline[0].last(), "closed");
    }

    #[test]
    fn a_square_inside_another_adds_no_outline() {
        let outline = union_outline(&[
            Area::new(square(0.0, 0.0, 10.0)),
            Area::new(square(2.0, 2.0, 2.0)),
        ]);
        assert!((length(&outline) - 40.0).abs() < 1e-6);
    }

    #[test]
    fn a_hole_adds_its_ring_to_the_outline() {
        let holed = Area::with_holes(square(0.0, 0.0, 10.0), vec![square(2.0, 2.0, 2.0)]);
        let outline = union_outline(&[holed]);
        assert_eq!(outline.len(), 2);
        assert!((length(&outline) - 48.0).abs() < 1e-6);
    }

    #[test]
    fn no_areas_no_outline() {
        assert!(union_outline(&[]).is_empty());
        assert!(union_outline(&[Area::new(vec![[0.0, 0.0], [1.0, 1.0]])]).is_empty());
    }
}
