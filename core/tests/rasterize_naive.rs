//! The rasterizer against the rule written out naively: every pixel centre of the window,
//! the distance to every segment, and an even-odd point-in-polygon test for ped crossings.
//! Random elements reach past the window, repeat points and self-intersect.

use hrmap_core::{
    rasterize, ElementClass, MapElement, QueryPrior, LOCAL_COLS, LOCAL_ROWS, QUERY_CELLS,
};
use proptest::prelude::*;

fn inside(p: [f64; 2], pts: &[[f64; 2]]) -> bool {
    let mut odd = false;
    for i in 0..pts.len() {
        let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
        if (a[0] <= p[0]) != (b[0] <= p[0]) {
            let y = a[1] + (p[0] - a[0]) * (b[1] - a[1]) / (b[0] - a[0]);
            if p[1] <= y {
                odd = !odd;
            }
        }
    }
    odd
}

/// Distance of `p` to the element's outline (and 0 inside a ped crossing).
fn dist_to_element(p: [f64; 2], e: &MapElement) -> f64 {
    let pts = &e.points_ego_m;
    let mut d = f64::INFINITY;
    for w in pts.windows(2) {
        d = d.min(hrmap_core::testing::point_segment_distance(p, w[0], w[1]));
    }
    if e.class.is_closed() {
        d = d.min(hrmap_core::testing::point_segment_distance(
            p,
            pts[pts.len() - 1],
            pts[0],
        ));
        if pts.len() >= 3 && inside(p, pts) {
            d = 0.0;
        }
    }
    d
}

fn element() -> impl Strategy<Value = MapElement> {
    let point = (-40.0f64..40.0, -25.0f64..25.0).prop_map(|(x, y)| [x, y]);
    (0usize..3, prop::collection::vec(point, 2..8), any::<bool>()).prop_map(
        |(k, mut pts, repeat)| {
            if repeat {
                let p = pts[0];
                pts.insert(1, p);
            }
            MapElement::new(ElementClass::ALL[k], pts)
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn rasterizer_matches_the_naive_rule(
        elements in prop::collection::vec(element(), 1..6),
        half_width in 0.1f64..2.0,
    ) {
        let raster = rasterize(&elements, half_width).unwrap();
        let mut mismatches = Vec::new();
        for k in 0..3 {
            for r in 0..LOCAL_ROWS {
                for c in 0..LOCAL_COLS {
                    let p = [30.0 - (r as f64 + 0.5) * 0.3, 15.0 - (c as f64 + 0.5) * 0.3];
                    let d = elements
                        .iter()
                        .filter(|e| e.class.channel() == k)
                        .map(|e| dist_to_element(p, e))
                        .fold(f64::INFINITY, f64::min);
                    // Away from the exact tie (1e-7 m), the two must agree.
                    if (d - half_width).abs() > 1e-7 && (raster.get(k, r, c) == 1) != (d <= half_width) {
                        mismatches.push((k, r, c, d));
                    }
                }
            }
        }
        prop_assert!(mismatches.is_empty(), "{} mismatches, first {:?}", mismatches.len(), &mismatches[..mismatches.len().min(5)]);
    }

    #[test]
    fn query_prior_lists_exactly_the_valid_cells(elements in prop::collection::vec(element(), 0..8)) {
        let local = rasterize(&elements, 0.45).unwrap();
        let q = QueryPrior::from_local(&local, QUERY_CELLS).unwrap();
        let mut want = Vec::new();
        for r in 0..100 {
            for c in 0..50 {
                let v: Vec<u8> = (0..3).map(|k| local.get(k, 2 * r, 2 * c)).collect();
                if v.contains(&1) {
                    want.push(((r * 50 + c) as i64, v));
                }
            }
        }
        prop_assert_eq!(q.kept(), want.len());
        for (slot, (cell, v)) in want.iter().enumerate() {
            prop_assert_eq!(q.cells()[slot], *cell);
            prop_assert_eq!(&q.labels()[slot * 3..slot * 3 + 3], v.as_slice());
        }
    }
}
