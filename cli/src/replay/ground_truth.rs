//! The ground truth a replay scores against, from a dataset's map elements, with the conventions
//! a map can be held to: line pieces that continue one another are one line
//! ([`hrmap_core::merge_polylines`]), and overlapping ped crossings are one crossing, the
//! exterior of their union (as MapTR's ground truth unites them). Both per-frame predictions
//! and the vector map are scored against it; the rasters the vehicles upload are unchanged
//! by it (the same pixels either way).

use hrmap_core::{merge_polylines, ElementClass, MapFrameElement};

use crate::datasets::outline::{union_exteriors, Area};

/// `elements` with lines merged and crossings united (crossings last, in the union's order).
pub fn scored_ground_truth(elements: &[MapFrameElement]) -> Vec<MapFrameElement> {
    let (crossings, lines): (Vec<&MapFrameElement>, Vec<&MapFrameElement>) = elements
        .iter()
        .partition(|e| e.class == ElementClass::PedCrossing);
    let lines: Vec<MapFrameElement> = lines.into_iter().cloned().collect();
    let mut out = merge_polylines(&lines);
    let areas: Vec<Area> = crossings
        .iter()
        .map(|c| Area::new(c.points_map_m.clone()))
        .collect();
    out.extend(
        union_exteriors(&areas)
            .into_iter()
            .map(|ring| MapFrameElement::new(ElementClass::PedCrossing, ring)),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossings_that_overlap_become_one_and_lines_that_continue_one_another_too() {
        let c = |x: f64| {
            MapFrameElement::new(
                ElementClass::PedCrossing,
                vec![[x, 0.0], [x + 4.0, 0.0], [x + 4.0, 10.0], [x, 10.0]],
            )
        };
        let d = |a: [f64; 2], b: [f64; 2]| MapFrameElement::new(ElementClass::Divider, vec![a, b]);
        let gt = scored_ground_truth(&[
            c(0.0),
            d([0.0, 20.0], [10.0, 20.0]),
            c(3.0),
            d([10.0, 20.0], [20.0, 20.0]),
            c(30.0),
        ]);
        let classes: Vec<ElementClass> = gt.iter().map(|e| e.class).collect();
        assert_eq!(
            classes,
            [
                ElementClass::Divider,
                ElementClass::PedCrossing,
                ElementClass::PedCrossing
            ]
        );
        assert_eq!(gt[0].points_map_m.len(), 3);
    }
}
