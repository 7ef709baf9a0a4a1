//! Ground-truth polylines merged where they continue one another: two dividers (or two
//! boundaries) that end at the same point, with no third element of their class ending there,
//! are one line (as shapely's `linemerge` joins them). Datasets store lines in pieces that
//! follow their lane graph (an Argoverse 2 lane segment's boundary ends where the segment does,
//! 1 to 30 m on the committed logs); a map, raster or vector, cannot know those joints, so the
//! vector map is scored against the merged lines.

use std::collections::HashMap;

use crate::{ElementClass, MapFrameElement};

/// Ends closer than this are the same point, metres (ends are quantized to this grid).
pub const MERGE_TOLERANCE_M: f64 = 0.001;

type Key = (i64, i64);

fn key(p: [f64; 2]) -> Key {
    (
        (p[0] / MERGE_TOLERANCE_M).round() as i64,
        (p[1] / MERGE_TOLERANCE_M).round() as i64,
    )
}

/// `elements` with each class's open polylines merged through every point where exactly two of
/// their ends meet (a chain that comes back to its start is closed: its last point repeats its
/// first). Crossings, closed polylines and elements of under two points are kept as they are.
/// Deterministic: elements come in the input order of their earliest piece; a merged line
/// starts at the far end of the chain behind that piece's first point (a loop, at that point).
pub fn merge_polylines(elements: &[MapFrameElement]) -> Vec<MapFrameElement> {
    let open = |e: &MapFrameElement| {
        e.class != ElementClass::PedCrossing
            && e.points_map_m.len() >= 2
            && key(e.points_map_m[0]) != key(e.points_map_m[e.points_map_m.len() - 1])
    };
    // Per class: each end point -> the (element, is_last_end) ends there.
    let mut ends: HashMap<(ElementClass, Key), Vec<(usize, bool)>> = HashMap::new();
    for (n, e) in elements.iter().enumerate().filter(|(_, e)| open(e)) {
        let pts = &e.points_map_m;
        ends.entry((e.class, key(pts[0])))
            .or_default()
            .push((n, false));
        ends.entry((e.class, key(pts[pts.len() - 1])))
            .or_default()
            .push((n, true));
    }
    // The other piece through the joint at element n's end `last` (None: not a two-way joint).
    let partner = |n: usize, last: bool| -> Option<(usize, bool)> {
        let e = &elements[n];
        let p = if last {
            e.points_map_m[e.points_map_m.len() - 1]
        } else {
            e.points_map_m[0]
        };
        match ends.get(&(e.class, key(p)))?.as_slice() {
            [a, b] if *a == (n, last) => Some(*b),
            [a, b] if *b == (n, last) => Some(*a),
            _ => None,
        }
    };
    let mut used = vec![false; elements.len()];
    let mut out = Vec::with_capacity(elements.len());
    for (n, e) in elements.iter().enumerate() {
        if used[n] {
            continue;
        }
        if !open(e) {
            used[n] = true;
            out.push(e.clone());
            continue;
        }
        // Walk back from n's first end to the chain's start (or all the way round a loop).
        let (mut start, mut start_at_last) = (n, false);
        let mut steps = 0;
        while let Some((m, m_end)) = partner(start, start_at_last) {
            // Entering m at m_end, its other end is the new outward end.
            (start, start_at_last) = (m, !m_end);
            steps += 1;
            if start == n || steps > elements.len() {
                // A loop: start at n's first point.
                (start, start_at_last) = (n, false);
                break;
            }
        }
        // Walk forward from `start`, leaving it through the end opposite its outward one.
        let mut points: Vec<[f64; 2]> = Vec::new();
        let (mut cur, mut enter_at_last) = (start, start_at_last);
        loop {
            used[cur] = true;
            let pts = &elements[cur].points_map_m;
            let forward: Vec<[f64; 2]> = if enter_at_last {
                pts.iter().rev().copied().collect()
            } else {
                pts.clone()
            };
            let skip = usize::from(!points.is_empty());
            points.extend_from_slice(&forward[skip..]);
            match partner(cur, !enter_at_last) {
                Some((m, m_end)) if !used[m] => (cur, enter_at_last) = (m, m_end),
                // The chain's end, or back at its start round a loop (whose last point, the
                // start's first, closes it).
                _ => break,
            }
        }
        out.push(MapFrameElement::new(e.class, points));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(class: ElementClass, pts: &[[f64; 2]]) -> MapFrameElement {
        MapFrameElement::new(class, pts.to_vec())
    }

    #[test]
    fn pieces_that_continue_one_another_become_one_line_whatever_their_directions() {
        let d = ElementClass::Divider;
        let merged = merge_polylines(&[
            line(d, &[[10.0, 0.0], [20.0, 0.0]]),
            line(d, &[[0.0, 0.0], [10.0, 0.0]]),
            // Reversed.
            line(d, &[[30.0, 0.0], [20.0, 0.0]]),
            // A boundary through the same points is another class.
            line(ElementClass::Boundary, &[[20.0, 0.0], [20.0, 10.0]]),
        ]);
        assert_eq!(merged.len(), 2, "{merged:?}");
        assert_eq!(
            merged[0].points_map_m,
            vec![[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]
        );
        assert_eq!(merged[1].class, ElementClass::Boundary);
    }

    #[test]
    fn a_three_way_joint_stays_cut_and_a_chain_round_a_loop_is_closed() {
        let d = ElementClass::Divider;
        let fork = merge_polylines(&[
            line(d, &[[0.0, 0.0], [10.0, 0.0]]),
            line(d, &[[10.0, 0.0], [20.0, 0.0]]),
            line(d, &[[10.0, 0.0], [10.0, 10.0]]),
        ]);
        assert_eq!(fork.len(), 3, "{fork:?}");
        let ring = merge_polylines(&[
            line(d, &[[0.0, 0.0], [10.0, 0.0]]),
            line(d, &[[10.0, 0.0], [10.0, 10.0]]),
            line(d, &[[0.0, 0.0], [10.0, 10.0]]),
        ]);
        assert_eq!(ring.len(), 1, "{ring:?}");
        let p = &ring[0].points_map_m;
        assert_eq!(p.len(), 4);
        assert_eq!(p[0], p[3]);
    }

    #[test]
    fn crossings_and_lone_lines_are_kept_as_they_are() {
        let c = line(
            ElementClass::PedCrossing,
            &[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
        );
        let l = line(ElementClass::Divider, &[[0.0, 0.0], [1.0, 0.0]]);
        assert_eq!(merge_polylines(&[c.clone(), l.clone()]), vec![c, l]);
        assert!(merge_polylines(&[]).is_empty());
    }
}
