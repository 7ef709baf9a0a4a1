//! A scene: the ground's drawable primitives built once from a location's map-frame
//! elements (dividers with their paint, ped crossings, road boundaries) and drivable areas,
//! with what does not change from frame to frame drawn from the seed (line widths, dash
//! phases, wear, surface colours), and a grid index for the per-sample lookups.

use hrmap_core::{ElementClass, MapFrameElement};

use crate::error::{RenderError, Result};
use crate::grid::{bbox_of, Bbox, Buckets, Grid};
use crate::look::{Look, Range};
use crate::noise::{hash2, NoiseTable, Rng};
use crate::paint::{LinePair, PaintBook, PaintColor, Pattern};

/// Centre-to-centre distance of a double line's two lines, metres.
const DOUBLE_LINE_GAP_M: f64 = 0.22;
/// Half the width of a curb at a road boundary, metres.
const CURB_HALF_WIDTH_M: f64 = 0.12;
/// Grid cell side, metres.
const CELL_M: f64 = 4.0;
/// Most cells a scene's grid has (the cells grow for a larger area).
const MAX_CELLS: usize = 4_000_000;

/// A painted line or a curb: what its segments share.
#[derive(Debug, Clone, PartialEq)]
pub struct Stroke {
    /// Half the line's width, metres.
    pub half_width_m: f64,
    /// Colour, linear RGB in [0, 1].
    pub rgb: [f32; 3],
    /// Dashes: (dash length, period, phase), metres; None for a continuous line.
    pub dash: Option<(f64, f64, f64)>,
    /// Fraction of its length worn away.
    pub wear: f64,
    /// Brightness the remaining paint loses.
    pub fade: f64,
    /// Its own seed (wear pieces, fading).
    pub seed: u64,
    /// A curb (not paint): vehicles park beside it.
    pub curb: bool,
}

/// One straight piece of a stroke.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Start, map metres.
    pub a: [f64; 2],
    /// Unit direction.
    pub dir: [f64; 2],
    /// Length, metres.
    pub len_m: f64,
    /// Distance along the stroke at `a`, metres.
    pub s0_m: f64,
    /// Index of its stroke.
    pub stroke: u32,
}

/// A zebra crossing: the polygon and its stripes (bars along the traffic, alternating along
/// the walking direction).
#[derive(Debug, Clone, PartialEq)]
pub struct Crossing {
    /// Outline, map metres.
    pub polygon: Vec<[f64; 2]>,
    /// Bounding box, map metres.
    pub bbox: Bbox,
    /// Unit walking direction (the polygon's longest side).
    pub axis: [f64; 2],
    /// Where the stripe phase is 0.
    pub origin: [f64; 2],
    /// Stripe period, metres.
    pub period_m: f64,
    /// Painted part of each period, metres.
    pub bar_m: f64,
    /// Fraction of stripes worn.
    pub wear: f64,
    /// Its own seed.
    pub seed: u64,
}

/// The colours of the ground.
#[derive(Debug, Clone, PartialEq)]
pub struct Surfaces {
    /// Asphalt, linear RGB.
    pub asphalt: [f32; 3],
    /// Sidewalk concrete.
    pub concrete: [f32; 3],
    /// Grass.
    pub grass: [f32; 3],
    /// Fraction of the off-road ground that is grass.
    pub grass_fraction: f64,
}

/// A location ready to render.
#[derive(Debug, Clone)]
pub struct Scene {
    pub(crate) grid: Grid,
    pub(crate) strokes: Vec<Stroke>,
    pub(crate) segments: Vec<Segment>,
    pub(crate) segment_buckets: Buckets,
    pub(crate) crossings: Vec<Crossing>,
    pub(crate) crossing_buckets: Buckets,
    /// Drivable-area edges, counter-clockwise polygons (interior on the left).
    pub(crate) edges: Vec<[[f64; 2]; 2]>,
    pub(crate) edge_buckets: Buckets,
    /// The winding number of the drivable areas at each cell centre.
    pub(crate) winding: Vec<i16>,
    /// Whether the source has drivable areas (without, all ground is road).
    pub(crate) has_drivable: bool,
    pub(crate) surfaces: Surfaces,
    /// The textures' and shade's noise.
    pub(crate) noise: NoiseTable,
}

/// What a scene is built from.
#[derive(Debug, Clone, Copy)]
pub struct SceneInput<'a> {
    /// Dividers, ped crossings and boundaries, map frame.
    pub elements: &'a [MapFrameElement],
    /// Drivable-area polygons, map frame (empty: the source has none).
    pub drivable: &'a [Vec<[f64; 2]>],
    /// The dividers' paint.
    pub paint: &'a PaintBook,
}

fn draw(rng: &mut Rng, (lo, hi): Range) -> f64 {
    if hi > lo {
        rng.range(lo, hi)
    } else {
        lo
    }
}

fn jitter(rng: &mut Rng, rgb: [f64; 3], amount: f64) -> [f32; 3] {
    let k = 1.0 + rng.range(-amount, amount);
    rgb.map(|c| ((c * k) * (1.0 + rng.range(-amount, amount) * 0.5)).clamp(0.0, 1.0) as f32)
}

/// A polyline moved sideways by `offset_m` (positive: to the left of its direction).
fn offset_polyline(points: &[[f64; 2]], offset_m: f64) -> Vec<[f64; 2]> {
    let normal = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = dx.hypot(dy).max(1e-12);
        [-dy / l, dx / l]
    };
    (0..points.len())
        .map(|k| {
            let before = (k > 0).then(|| normal(points[k - 1], points[k]));
            let after = (k + 1 < points.len()).then(|| normal(points[k], points[k + 1]));
            let n = match (before, after) {
                (Some(a), Some(b)) => {
                    let s = [a[0] + b[0], a[1] + b[1]];
                    let l = s[0].hypot(s[1]);
                    if l < 1e-6 {
                        a
                    } else {
                        [s[0] / l, s[1] / l]
                    }
                }
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => [0.0, 0.0],
            };
            [
                points[k][0] + n[0] * offset_m,
                points[k][1] + n[1] * offset_m,
            ]
        })
        .collect()
}

fn signed_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|k| {
            let (a, b) = (poly[k], poly[(k + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

fn element_seed(seed: u64, e: &MapFrameElement) -> u64 {
    let mut h = hash2(seed, e.class.channel() as u64);
    for p in &e.points_map_m {
        h = hash2(h, (p[0] * 1000.0).round() as i64 as u64);
        h = hash2(h, (p[1] * 1000.0).round() as i64 as u64);
    }
    h
}

fn finite(points: &[[f64; 2]]) -> bool {
    points
        .iter()
        .flatten()
        .all(|v| v.is_finite() && v.abs() < 1e8)
}

struct Builder {
    strokes: Vec<Stroke>,
    segments: Vec<Segment>,
    rng: Rng,
}

impl Builder {
    fn add_stroke(&mut self, points: &[[f64; 2]], stroke: Stroke) {
        let id = self.strokes.len() as u32;
        self.strokes.push(stroke);
        let mut s = 0.0;
        for w in points.windows(2) {
            let (dx, dy) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
            let len_m = dx.hypot(dy);
            if len_m < 1e-9 {
                continue;
            }
            self.segments.push(Segment {
                a: w[0],
                dir: [dx / len_m, dy / len_m],
                len_m,
                s0_m: s,
                stroke: id,
            });
            s += len_m;
        }
    }

    fn paint_stroke(&mut self, look: &Look, color: PaintColor, pattern: Pattern) -> Stroke {
        let rng = &mut self.rng;
        let rgb = match color {
            PaintColor::White => jitter(rng, [0.86, 0.86, 0.83], 0.06),
            PaintColor::Yellow => jitter(rng, [0.88, 0.70, 0.16], 0.06),
        };
        let dash = match pattern {
            Pattern::Solid => None,
            Pattern::Dashed => {
                let on = draw(rng, look.dash_m);
                let period = on + draw(rng, look.gap_m);
                Some((on, period, rng.range(0.0, period)))
            }
        };
        Stroke {
            half_width_m: draw(rng, look.line_width_m) / 2.0,
            rgb,
            dash,
            wear: draw(rng, look.wear),
            fade: draw(rng, look.fade),
            seed: rng.next_u64(),
            curb: false,
        }
    }
}

impl Scene {
    /// Builds a scene; `seed` draws what the look leaves open. Fails when there is nothing
    /// to draw or an element has non-finite points.
    pub fn build(input: SceneInput<'_>, look: &Look, seed: u64) -> Result<Self> {
        look.validate()?;
        if input.elements.is_empty() && input.drivable.is_empty() {
            return Err(RenderError::Scene(
                "the map source has no element and no drivable area to draw".into(),
            ));
        }
        for e in input.elements {
            if !finite(&e.points_map_m) {
                return Err(RenderError::Scene(format!(
                    "a {} has a non-finite or far-off point",
                    e.class
                )));
            }
        }
        let mut b = Builder {
            strokes: Vec::new(),
            segments: Vec::new(),
            rng: Rng::new(seed),
        };
        let mut surface_rng = Rng::new(seed ^ 0x5f_ace5);
        let mut crossings = Vec::new();
        let mut all_points: Vec<[f64; 2]> = Vec::new();
        for e in input.elements {
            let pts = &e.points_map_m;
            if pts.len() < 2 {
                continue;
            }
            all_points.extend_from_slice(pts);
            // Each element's look comes from the seed and its own points, so an element
            // looks the same whatever else the world holds (a changed world's unchanged
            // elements keep their paint).
            b.rng = Rng::new(element_seed(seed, e));
            match e.class {
                ElementClass::Divider => {
                    let paint = input.paint.paint_of(pts);
                    match paint.lines {
                        LinePair::Single(p) => {
                            let s = b.paint_stroke(look, paint.color, p);
                            b.add_stroke(pts, s);
                        }
                        LinePair::Double(left, right) => {
                            for (p, side) in [(left, 1.0), (right, -1.0)] {
                                let s = b.paint_stroke(look, paint.color, p);
                                b.add_stroke(
                                    &offset_polyline(pts, side * DOUBLE_LINE_GAP_M / 2.0),
                                    s,
                                );
                            }
                        }
                    }
                }
                ElementClass::Boundary => {
                    let rgb = jitter(&mut b.rng, [0.66, 0.65, 0.62], 0.05);
                    let seed = b.rng.next_u64();
                    b.add_stroke(
                        pts,
                        Stroke {
                            half_width_m: CURB_HALF_WIDTH_M,
                            rgb,
                            dash: None,
                            wear: 0.0,
                            fade: 0.0,
                            seed,
                            curb: true,
                        },
                    );
                }
                ElementClass::PedCrossing if pts.len() >= 3 => {
                    let n = pts.len();
                    let (mut best, mut axis) = (0.0, [1.0, 0.0]);
                    for k in 0..n {
                        let (a, c) = (pts[k], pts[(k + 1) % n]);
                        let (dx, dy) = (c[0] - a[0], c[1] - a[1]);
                        let l = dx.hypot(dy);
                        if l > best {
                            best = l;
                            axis = [dx / l, dy / l];
                        }
                    }
                    let rng = &mut b.rng;
                    let bar_m = rng.range(0.45, 0.6);
                    crossings.push(Crossing {
                        bbox: bbox_of(pts, 0.0),
                        polygon: pts.clone(),
                        axis,
                        origin: pts[0],
                        period_m: bar_m + rng.range(0.45, 0.7),
                        bar_m,
                        wear: draw(rng, look.wear) * 0.5,
                        seed: rng.next_u64(),
                    });
                }
                ElementClass::PedCrossing => {}
            }
        }
        let mut edges = Vec::new();
        for poly in input.drivable {
            if poly.len() < 3 || !finite(poly) {
                continue;
            }
            all_points.extend_from_slice(poly);
            let ccw = signed_area(poly) >= 0.0;
            let n = poly.len();
            for k in 0..n {
                let (p, q) = (poly[k], poly[(k + 1) % n]);
                edges.push(if ccw { [p, q] } else { [q, p] });
            }
        }
        if all_points.is_empty() {
            return Err(RenderError::Scene(
                "the map source has no element with two points to draw".into(),
            ));
        }
        let grid = Grid::covering(bbox_of(&all_points, 30.0), CELL_M, MAX_CELLS);
        let margin = |s: &Stroke| s.half_width_m + 0.05;
        let seg_boxes: Vec<Bbox> = b
            .segments
            .iter()
            .map(|s| {
                let e = [s.a[0] + s.dir[0] * s.len_m, s.a[1] + s.dir[1] * s.len_m];
                bbox_of(&[s.a, e], margin(&b.strokes[s.stroke as usize]))
            })
            .collect();
        let crossing_boxes: Vec<Bbox> = crossings
            .iter()
            .map(|c| bbox_of(&c.polygon, 0.05))
            .collect();
        let edge_boxes: Vec<Bbox> = edges.iter().map(|e| bbox_of(e, 1e-6)).collect();
        let winding = winding_at_centres(&grid, &edges);
        let rng = &mut surface_rng;
        let surfaces = Surfaces {
            asphalt: jitter(rng, [0.30, 0.30, 0.31], 0.18),
            concrete: jitter(rng, [0.58, 0.57, 0.54], 0.10),
            grass: jitter(rng, [0.24, 0.36, 0.15], 0.15),
            grass_fraction: rng.range(0.0, 0.6),
        };
        Ok(Self {
            segment_buckets: Buckets::build(&grid, &seg_boxes),
            crossing_buckets: Buckets::build(&grid, &crossing_boxes),
            edge_buckets: Buckets::build(&grid, &edge_boxes),
            has_drivable: !edges.is_empty(),
            grid,
            strokes: b.strokes,
            segments: b.segments,
            crossings,
            edges,
            winding,
            surfaces,
            noise: NoiseTable::new(seed),
        })
    }

    /// The segments of paint (`curb == false`) or curbs within `radius_m` of a map point.
    pub fn segments_near(&self, p: [f64; 2], radius_m: f64, curb: bool) -> Vec<Segment> {
        let (is, js) = self.grid.span([
            p[0] - radius_m,
            p[1] - radius_m,
            p[0] + radius_m,
            p[1] + radius_m,
        ]);
        let mut ids: Vec<u32> = Vec::new();
        for j in js {
            for i in is.clone() {
                ids.extend(self.segment_buckets.get(j * self.grid.nx + i));
            }
        }
        ids.sort_unstable();
        ids.dedup();
        ids.into_iter()
            .map(|k| self.segments[k as usize])
            .filter(|s| self.strokes[s.stroke as usize].curb == curb)
            .collect()
    }

    /// Whether a map point is on the road: inside a drivable area (everywhere, for a source
    /// without them).
    pub fn on_road(&self, p: [f64; 2]) -> bool {
        if !self.has_drivable {
            return true;
        }
        match self.grid.cell_of(p[0], p[1]) {
            Some(cell) => self.winding_in(cell, p) != 0,
            None => false,
        }
    }

    /// The winding number at `p` in `cell`: the centre's, plus the edges crossed on the way.
    #[inline]
    pub(crate) fn winding_in(&self, cell: usize, p: [f64; 2]) -> i32 {
        let c = self.grid.centre(cell);
        let mut w = i32::from(self.winding[cell]);
        for &e in self.edge_buckets.get(cell) {
            let [a, b] = self.edges[e as usize];
            let side = |q: [f64; 2]| (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]);
            let (sc, sp) = (side(c), side(p));
            if (sc < 0.0) == (sp < 0.0) {
                continue;
            }
            // The segment c-p crosses the edge's line; does it cross the edge itself?
            let side2 = |q: [f64; 2]| (p[0] - c[0]) * (q[1] - c[1]) - (p[1] - c[1]) * (q[0] - c[0]);
            if (side2(a) < 0.0) == (side2(b) < 0.0) {
                continue;
            }
            w += if sp >= 0.0 { 1 } else { -1 };
        }
        w
    }
}

/// The winding number of counter-clockwise edges at every cell centre, by scanlines.
fn winding_at_centres(grid: &Grid, edges: &[[[f64; 2]; 2]]) -> Vec<i16> {
    let mut out = vec![0i16; grid.len()];
    let mut rows: Vec<Vec<(f64, i16)>> = vec![Vec::new(); grid.ny];
    for &[a, b] in edges {
        let (lo, hi) = (a[1].min(b[1]), a[1].max(b[1]));
        if hi <= lo {
            continue;
        }
        let (_, js) = grid.span([a[0].min(b[0]), lo, a[0].max(b[0]), hi]);
        for j in js {
            let y = grid.y0_m + (j as f64 + 0.5) * grid.cell_m;
            // Half-open in y so a vertex on the scanline counts once.
            if !(lo <= y && y < hi) {
                continue;
            }
            let x = a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            // Upward edges (interior on the left, i.e. to the west) add one to the points
            // on their left.
            rows[j].push((x, if b[1] > a[1] { 1 } else { -1 }));
        }
    }
    for (j, row) in rows.iter_mut().enumerate() {
        if row.is_empty() {
            continue;
        }
        row.sort_by(|p, q| p.0.total_cmp(&q.0));
        // Winding at a point = sum of the directions of the crossings to its right.
        let mut right: i16 = row.iter().map(|c| c.1).sum();
        let mut k = 0;
        for i in 0..grid.nx {
            let x = grid.x0_m + (i as f64 + 0.5) * grid.cell_m;
            while k < row.len() && row[k].0 < x {
                right -= row[k].1;
                k += 1;
            }
            out[j * grid.nx + i] = right;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, side: f64, ccw: bool) -> Vec<[f64; 2]> {
        let mut p = vec![
            [x0, y0],
            [x0 + side, y0],
            [x0 + side, y0 + side],
            [x0, y0 + side],
        ];
        if !ccw {
            p.reverse();
        }
        p
    }

    #[test]
    fn drivable_areas_are_inside_whatever_their_orientation_and_overlap() {
        let elements = vec![MapFrameElement::new(
            ElementClass::Divider,
            vec![[0.0, 0.0], [50.0, 0.0]],
        )];
        let drivable = vec![
            square(0.0, 0.0, 21.0, true),
            square(10.3, 10.3, 20.0, false),
        ];
        let book = PaintBook::default();
        let scene = Scene::build(
            SceneInput {
                elements: &elements,
                drivable: &drivable,
                paint: &book,
            },
            &Look::clean(),
            1,
        )
        .unwrap();
        for (p, inside) in [
            ([5.0, 5.0], true),
            ([15.0, 15.0], true),
            ([25.0, 25.0], true),
            ([25.0, 5.0], false),
            ([5.0, 25.0], false),
            ([-3.0, 1.0], false),
            ([20.9, 0.5], true),
            ([21.1, 0.5], false),
        ] {
            assert_eq!(scene.on_road(p), inside, "{p:?}");
        }
    }

    #[test]
    fn an_empty_source_is_refused() {
        let book = PaintBook::default();
        let e = Scene::build(
            SceneInput {
                elements: &[],
                drivable: &[],
                paint: &book,
            },
            &Look::urban(),
            1,
        )
        .unwrap_err();
        assert!(e.to_string().contains("no element"), "{e}");
    }

    #[test]
    fn a_double_line_becomes_two_offset_strokes() {
        let line = vec![[0.0, 0.0], [10.0, 0.0]];
        let mut book = PaintBook::default();
        book.insert(
            &line,
            crate::paint::Paint::from_av2("DOUBLE_SOLID_YELLOW").unwrap(),
        );
        let elements = vec![MapFrameElement::new(ElementClass::Divider, line)];
        let scene = Scene::build(
            SceneInput {
                elements: &elements,
                drivable: &[],
                paint: &book,
            },
            &Look::clean(),
            1,
        )
        .unwrap();
        assert_eq!(scene.strokes.len(), 2);
        let ys: Vec<f64> = scene.segments.iter().map(|s| s.a[1]).collect();
        assert_eq!(ys.len(), 2);
        assert!(
            (ys[0] - 0.11).abs() < 1e-9 && (ys[1] + 0.11).abs() < 1e-9,
            "{ys:?}"
        );
    }
}
