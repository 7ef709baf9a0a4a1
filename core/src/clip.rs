//! Clipping ego-frame elements to the 60 m x 30 m window (`|x| <= 30`, `|y| <= 15`), as
//! MapTR/StreamMapNet clip their ground truth: a polyline becomes the pieces of it inside the
//! window (Liang-Barsky per segment, consecutive pieces joined), a polygon becomes its
//! intersection with the window (Sutherland-Hodgman; the window is convex).

use crate::element::{ElementClass, MapElement};
use crate::grid::{LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M};

/// The part `[t0, t1]` of the segment `a -> b` inside the window, if any.
fn clip_segment(a: [f64; 2], b: [f64; 2]) -> Option<(f64, f64)> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a[0] + LOCAL_HALF_LENGTH_M),
        (dx, LOCAL_HALF_LENGTH_M - a[0]),
        (-dy, a[1] + LOCAL_HALF_WIDTH_M),
        (dy, LOCAL_HALF_WIDTH_M - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// The point at `t` along `a -> b`; exactly `a` at 0 and `b` at 1 (`a + (b - a)` can differ
/// from `b` in the last bit, which would cut a line at a vertex inside the window).
fn lerp(a: [f64; 2], b: [f64; 2], t: f64) -> [f64; 2] {
    if t <= 0.0 {
        a
    } else if t >= 1.0 {
        b
    } else {
        [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
    }
}

/// The pieces of a polyline inside the window, each with at least two distinct points. A
/// closed polyline (its last point its first) is cut only where it leaves the window: a piece
/// through its first point is one piece.
pub fn clip_polyline(points: &[[f64; 2]]) -> Vec<Vec<[f64; 2]>> {
    let mut pieces: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut current: Vec<[f64; 2]> = Vec::new();
    for w in points.windows(2) {
        match clip_segment(w[0], w[1]) {
            Some((t0, t1)) => {
                let (p, q) = (lerp(w[0], w[1], t0), lerp(w[0], w[1], t1));
                if current.last() != Some(&p) {
                    if current.len() >= 2 {
                        pieces.push(std::mem::take(&mut current));
                    }
                    current.clear();
                    current.push(p);
                }
                if q != p {
                    current.push(q);
                }
                if t1 < 1.0 && current.len() >= 2 {
                    pieces.push(std::mem::take(&mut current));
                }
            }
            None => {
                if current.len() >= 2 {
                    pieces.push(std::mem::take(&mut current));
                }
                current.clear();
            }
        }
    }
    if current.len() >= 2 {
        pieces.push(current);
    }
    // A closed polyline (a ring) has no end: its last piece runs on into its first across
    // the seam where it starts.
    let closed = points.len() > 2 && points.first() == points.last();
    if closed && pieces.len() >= 2 {
        let (first, last) = (&pieces[0], &pieces[pieces.len() - 1]);
        if first[0] == points[0] && last[last.len() - 1] == points[0] {
            let first = pieces.remove(0);
            let last = pieces.last_mut().expect("two pieces");
            last.extend_from_slice(&first[1..]);
        }
    }
    pieces
}

/// A closed polygon (last point joins the first) intersected with the window; empty when they
/// do not overlap.
pub fn clip_polygon(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut poly: Vec<[f64; 2]> = points.to_vec();
    // (axis, sign, limit): keep sign * p[axis] <= limit.
    for (axis, sign, limit) in [
        (0, 1.0, LOCAL_HALF_LENGTH_M),
        (0, -1.0, LOCAL_HALF_LENGTH_M),
        (1, 1.0, LOCAL_HALF_WIDTH_M),
        (1, -1.0, LOCAL_HALF_WIDTH_M),
    ] {
        if poly.is_empty() {
            break;
        }
        let inside = |p: &[f64; 2]| sign * p[axis] <= limit;
        let mut out = Vec::with_capacity(poly.len() + 4);
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            let (ia, ib) = (inside(&a), inside(&b));
            if ia {
                out.push(a);
            }
            if ia != ib {
                let t = (limit - sign * a[axis]) / (sign * (b[axis] - a[axis]));
                let mut p = lerp(a, b, t);
                p[axis] = sign * limit; // exactly on the edge
                out.push(p);
            }
        }
        poly = out;
    }
    poly.dedup();
    if poly.len() >= 2 && poly.first() == poly.last() {
        poly.pop();
    }
    if poly.len() < 3 {
        poly.clear();
    }
    poly
}

/// Elements clipped to the window: polylines split into their inside pieces, crossings
/// intersected with it; what lies wholly outside is dropped.
pub fn clip_to_window(elements: &[MapElement]) -> Vec<MapElement> {
    let mut out = Vec::with_capacity(elements.len());
    for e in elements {
        if e.class == ElementClass::PedCrossing {
            let poly = clip_polygon(&e.points_ego_m);
            if !poly.is_empty() {
                out.push(MapElement::new(e.class, poly));
            }
        } else {
            out.extend(
                clip_polyline(&e.points_ego_m)
                    .into_iter()
                    .map(|p| MapElement::new(e.class, p)),
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ring_is_not_cut_at_its_seam() {
        // Starts and ends at (0, 0), inside; leaves the window at x = 30.
        let ring = [[0.0, 0.0], [40.0, 0.0], [40.0, 5.0], [0.0, 5.0], [0.0, 0.0]];
        let pieces = clip_polyline(&ring);
        assert_eq!(
            pieces,
            vec![vec![[30.0, 5.0], [0.0, 5.0], [0.0, 0.0], [30.0, 0.0]]]
        );
        // Wholly inside, a ring stays closed.
        let small = [[0.0, 0.0], [4.0, 0.0], [4.0, 5.0], [0.0, 0.0]];
        assert_eq!(clip_polyline(&small), vec![small.to_vec()]);
    }

    #[test]
    fn a_line_inside_the_window_stays_one_piece_whatever_its_vertices() {
        // 19.5 + (-3.9 - 19.5) * 1.0 is -3.8999999999999986 in f64: the vertex at x = -3.9
        // must not cut the line.
        let line = [
            [-30.0, 5.2],
            [19.5, 5.2],
            [-3.9, 5.0],
            [20.7, 4.7],
            [29.9, 4.6],
        ];
        assert_eq!(clip_polyline(&line), vec![line.to_vec()]);
        let far = [[-40.0, 1.0], [19.5, 1.3], [-3.9, 1.1], [40.0, 1.0]];
        let pieces = clip_polyline(&far);
        assert_eq!(pieces.len(), 1, "{pieces:?}");
        assert_eq!(pieces[0][1..3], far[1..3]);
    }

    #[test]
    fn a_line_through_the_window_is_cut_at_its_edges() {
        assert_eq!(
            clip_polyline(&[[-50.0, 0.0], [50.0, 0.0]]),
            vec![vec![[-30.0, 0.0], [30.0, 0.0]]]
        );
        // Inside points are kept; the exit point is added.
        assert_eq!(
            clip_polyline(&[[0.0, 0.0], [10.0, 5.0], [10.0, 40.0]]),
            vec![vec![[0.0, 0.0], [10.0, 5.0], [10.0, 15.0]]]
        );
    }

    #[test]
    fn a_line_leaving_and_reentering_gives_two_pieces() {
        let pieces = clip_polyline(&[[0.0, 0.0], [0.0, 20.0], [10.0, 20.0], [10.0, 0.0]]);
        assert_eq!(
            pieces,
            vec![
                vec![[0.0, 0.0], [0.0, 15.0]],
                vec![[10.0, 15.0], [10.0, 0.0]]
            ]
        );
    }

    #[test]
    fn a_line_outside_or_touching_a_corner_gives_nothing() {
        assert!(clip_polyline(&[[40.0, 0.0], [50.0, 0.0]]).is_empty());
        assert!(clip_polyline(&[[31.0, 14.0], [29.0, 16.0]]).is_empty());
    }

    #[test]
    fn a_polygon_across_the_front_edge_is_cut_to_the_window() {
        let clipped = clip_polygon(&[[25.0, -2.0], [35.0, -2.0], [35.0, 2.0], [25.0, 2.0]]);
        assert_eq!(
            clipped,
            vec![[25.0, -2.0], [30.0, -2.0], [30.0, 2.0], [25.0, 2.0]]
        );
        assert!(clip_polygon(&[[40.0, 0.0], [45.0, 0.0], [45.0, 5.0]]).is_empty());
        let all = clip_polygon(&[
            [-100.0, -100.0],
            [100.0, -100.0],
            [100.0, 100.0],
            [-100.0, 100.0],
        ]);
        assert_eq!(all.len(), 4);
        assert!(all.contains(&[30.0, 15.0]) && all.contains(&[-30.0, -15.0]));
    }
}
