//! Vectors from a map region: per class, the elements a raster map holds, in map metres, as
//! map consumers (planners, map QA, the MapTR evaluation) use them. Pure and deterministic: the
//! same region and parameters give the same elements in the same order.
//!
//! A pixel belongs to an element when its value is above the threshold (a map's prior
//! threshold `S_th`). Then, per class:
//! - **dividers and boundaries** (polylines): the pixels are thinned to a one-pixel skeleton
//!   (Zhang and Suen's two sub-iterations), the skeleton is cut at its end and branch pixels
//!   into paths (8-connected; adjacent branch pixels are one node, and a node that joins exactly
//!   two paths, such as a skeleton's staircase, joins them into one), and each path is
//!   simplified (Douglas and Peucker, at [`VectorizeParams::tolerance_m`]). A path with no end
//!   (a ring) comes back closed: its last point repeats its first.
//! - **ped crossings** (polygons): each 8-connected component's outline
//!   ([`crate::vectorize_outline`]: overlapping crossings are one, as the ground truth unites
//!   them), its pixel centres simplified as a ring (Douglas and Peucker), counter-clockwise,
//!   then moved inwards by [`VectorizeParams::crossing_inset_m`]; the first point not repeated.
//!
//! Elements shorter than [`VectorizeParams::min_length_m`] (polylines) or smaller than
//! [`VectorizeParams::min_area_m2`] (crossings) are left out. An element's confidence is the
//! mean value of its pixels over 255. Coordinates are pixel centres: global pixel `(i, j)` is
//! at `((i + 0.5) * 0.3, (j + 0.5) * 0.3)` m.

use crate::testing::point_segment_distance;
use crate::vectorize_outline::crossing_outlines;
use crate::{CoreError, ElementClass, CHANNELS, RES_M};

/// How a region is vectorized.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VectorizeParams {
    /// A pixel is part of an element when its value is above this.
    pub threshold: u8,
    /// Douglas-Peucker tolerance of polylines, metres.
    pub tolerance_m: f64,
    /// Shortest polyline kept, metres.
    pub min_length_m: f64,
    /// Smallest crossing kept (its hull's area), square metres.
    pub min_area_m2: f64,
    /// Crossings whose pixels meet at a neck up to about twice this wide are told apart
    /// (pixels farther than this from the mask's edge seed one crossing each:
    /// [`crate::vectorize_outline`]), metres.
    pub crossing_neck_m: f64,
    /// Crossings are moved inwards by this, metres: a map's crossing is its polygon filled and
    /// its outline stroked ([`crate::DEFAULT_HALF_WIDTH_M`], 0.45 m), so the hull of its pixel
    /// centres lies up to that far outside the polygon.
    pub crossing_inset_m: f64,
    /// Skeleton spurs shorter than this (from a free end to a branch) are dropped, metres.
    pub spur_m: f64,
}

impl VectorizeParams {
    /// The defaults for a map whose prior threshold is `threshold`: a tolerance of one pixel
    /// (0.3 m: a skeleton's steps along a slanted line stray up to about that far), polylines of
    /// at least 1 m, crossings of at least 1 m², skeleton spurs and bridges under 1.5 m
    /// dropped, crossings that touch at necks up to about 1.2 m wide told apart, crossings moved
    /// 0.3 m inwards.
    pub fn with_threshold(threshold: u8) -> Self {
        Self {
            threshold,
            tolerance_m: RES_M,
            min_length_m: 1.0,
            min_area_m2: 1.0,
            crossing_neck_m: 1.2,
            crossing_inset_m: 0.3,
            spur_m: 1.5,
        }
    }

    fn check(&self) -> Result<(), CoreError> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if ok(self.tolerance_m)
            && ok(self.min_length_m)
            && ok(self.min_area_m2)
            && ok(self.spur_m)
            && ok(self.crossing_inset_m)
            && ok(self.crossing_neck_m)
            && self.crossing_neck_m <= 100.0
            && self.crossing_inset_m <= 100.0
            && self.spur_m <= 100.0
        {
            Ok(())
        } else {
            Err(CoreError::InvalidRegion(format!(
                "vectorize: tolerance, minimum length and minimum area must be finite and \
                 >= 0, got {self:?}"
            )))
        }
    }
}

/// One element of a vectorized map.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorElement {
    /// Class (raster channel).
    pub class: ElementClass,
    /// Points in map metres: a polyline, or a crossing's polygon (the last point joins the
    /// first).
    pub points_map_m: Vec<[f64; 2]>,
    /// Mean value of its pixels over 255.
    pub confidence: f64,
}

/// The elements of a region in [`crate::read_region`]'s layout (`[3, height, width]`, element
/// `[k, j - j0, i - i0]`), by class in channel order, each class's in the order of their first
/// pixel (row by row).
pub fn vectorize_region(
    region: &[u8],
    i0: i64,
    j0: i64,
    width: u32,
    height: u32,
    params: &VectorizeParams,
) -> Result<Vec<VectorElement>, CoreError> {
    params.check()?;
    let (w, h) = (width as usize, height as usize);
    let plane_len = w.checked_mul(h).ok_or_else(|| {
        CoreError::InvalidRegion(format!("vectorize: a {width} x {height} region"))
    })?;
    if region.len() != CHANNELS * plane_len {
        return Err(CoreError::WrongSize {
            what: "region",
            expected: CHANNELS * plane_len,
            got: region.len(),
        });
    }
    let grid = Grid { w, h, i0, j0 };
    let mut out = Vec::new();
    for class in ElementClass::ALL {
        let k = class.channel();
        let plane = &region[k * plane_len..(k + 1) * plane_len];
        let mask = Mask::above(plane, &grid, params.threshold);
        if class == ElementClass::PedCrossing {
            crossings(&mask, plane, &grid, params, &mut out);
        } else {
            polylines(class, mask, plane, &grid, params, &mut out);
        }
    }
    Ok(out)
}

/// A region's size and place in the global pixel grid.
struct Grid {
    w: usize,
    h: usize,
    i0: i64,
    j0: i64,
}

impl Grid {
    /// Map metres of region pixel `(x, y)`'s centre.
    fn centre(&self, x: usize, y: usize) -> [f64; 2] {
        [
            ((self.i0 + x as i64) as f64 + 0.5) * RES_M,
            ((self.j0 + y as i64) as f64 + 0.5) * RES_M,
        ]
    }
}

/// A binary image with a one-pixel border of zeros, so that every pixel of the region has its
/// eight neighbours in the buffer.
struct Mask {
    stride: usize,
    bits: Vec<bool>,
}

/// Offsets of the eight neighbours, clockwise from north: N, NE, E, SE, S, SW, W, NW (rows grow
/// southwards in the buffer).
pub(crate) fn ring(stride: usize) -> [isize; 8] {
    let s = stride as isize;
    [-s, -s + 1, 1, s + 1, s, s - 1, -1, -s - 1]
}

impl Mask {
    fn above(plane: &[u8], grid: &Grid, threshold: u8) -> Self {
        let stride = grid.w + 2;
        let mut bits = vec![false; stride * (grid.h + 2)];
        for y in 0..grid.h {
            for x in 0..grid.w {
                bits[(y + 1) * stride + x + 1] = plane[y * grid.w + x] > threshold;
            }
        }
        Self { stride, bits }
    }

    /// Region pixel `(x, y)` of buffer index `p`.
    fn xy(&self, p: usize) -> (usize, usize) {
        (p % self.stride - 1, p / self.stride - 1)
    }

    fn neighbours(&self, p: usize) -> [bool; 8] {
        ring(self.stride).map(|d| self.bits[p.wrapping_add_signed(d)])
    }

    fn set_pixels(&self) -> Vec<usize> {
        (0..self.bits.len()).filter(|&p| self.bits[p]).collect()
    }

    /// Zhang-Suen thinning to a one-pixel skeleton (8-connected).
    fn thin(&mut self) {
        let mut live = self.set_pixels();
        loop {
            let mut changed = false;
            for step in 0..2 {
                let remove: Vec<usize> = live
                    .iter()
                    .copied()
                    .filter(|&p| self.removable(p, step))
                    .collect();
                changed |= !remove.is_empty();
                for p in remove {
                    self.bits[p] = false;
                }
                live.retain(|&p| self.bits[p]);
            }
            if !changed {
                break;
            }
        }
        self.drop_redundant();
    }

    /// Removes, one at a time in buffer order, each skeleton pixel whose neighbours stay
    /// connected without it (the corner of a staircase step, which would otherwise make its
    /// two neighbours and itself a triangle of branch pixels); ends are kept.
    fn drop_redundant(&mut self) {
        for p in self.set_pixels() {
            let n = self.neighbours(p);
            if n.iter().filter(|&&b| b).count() >= 2 && neighbour_groups(n) == 1 {
                self.bits[p] = false;
            }
        }
    }

    fn removable(&self, p: usize, step: usize) -> bool {
        let n = self.neighbours(p);
        let count = n.iter().filter(|&&b| b).count();
        if !(2..=6).contains(&count) {
            return false;
        }
        let rises = (0..8).filter(|&i| !n[i] && n[(i + 1) % 8]).count();
        if rises != 1 {
            return false;
        }
        let [north, _, east, _, south, _, west, _] = n;
        if step == 0 {
            !(east && south && (north || west))
        } else {
            !(north && west && (east || south))
        }
    }
}

/// How many 8-connected groups the set pixels of a neighbourhood ([`ring`]'s order) form
/// among themselves: consecutive positions touch, and so do the two either side of a corner
/// position (N and E, E and S, S and W, W and N).
fn neighbour_groups(n: [bool; 8]) -> usize {
    let mut group = [usize::MAX; 8];
    let mut groups = 0;
    for start in 0..8 {
        if !n[start] || group[start] != usize::MAX {
            continue;
        }
        let mut stack = vec![start];
        group[start] = groups;
        while let Some(i) = stack.pop() {
            let mut touching = vec![(i + 1) % 8, (i + 7) % 8];
            if i % 2 == 0 {
                touching.extend([(i + 2) % 8, (i + 6) % 8]);
            }
            for t in touching {
                if n[t] && group[t] == usize::MAX {
                    group[t] = groups;
                    stack.push(t);
                }
            }
        }
        groups += 1;
    }
    groups
}

/// The polylines of a line class's pixels.
fn polylines(
    class: ElementClass,
    mut mask: Mask,
    plane: &[u8],
    grid: &Grid,
    params: &VectorizeParams,
    out: &mut Vec<VectorElement>,
) {
    mask.thin();
    let spur_px = (params.spur_m / RES_M).round() as usize;
    for (path, closed) in skeleton_paths(&mask, spur_px) {
        let points: Vec<[f64; 2]> = path
            .iter()
            .map(|&p| {
                let (x, y) = mask.xy(p);
                grid.centre(x, y)
            })
            .collect();
        if length(&points) < params.min_length_m {
            continue;
        }
        let confidence = mean_value(path.iter().map(|&p| mask.xy(p)), plane, grid);
        // A ring's first and last points are the same pixel: both kept by the simplification.
        let points = simplify(&points, params.tolerance_m);
        debug_assert!(!closed || points.first() == points.last());
        out.push(VectorElement {
            class,
            points_map_m: points,
            confidence,
        });
    }
}

/// The skeleton's paths (buffer indices) and whether each is a ring: from node to node, joined
/// through the nodes that join exactly two and through branches where two paths run straight
/// on ([`continuations`]), in the order of their first pixel. Spurs (a path
/// of under `spur_px` pixels from a free end to a branch) are dropped first, shortest first,
/// then bridges (under `spur_px` pixels between two branches), so that a branch they made joins
/// the two paths left through it.
fn skeleton_paths(mask: &Mask, spur_px: usize) -> Vec<(Vec<usize>, bool)> {
    let ring = ring(mask.stride);
    let pixels = mask.set_pixels();
    let degree = |p: usize| {
        ring.iter()
            .filter(|&&d| mask.bits[p.wrapping_add_signed(d)])
            .count()
    };
    // Nodes: pixels that do not continue a path (ends, branches); adjacent ones are one node.
    let mut node_of = vec![usize::MAX; mask.bits.len()];
    let mut nodes = 0;
    for &p in &pixels {
        if degree(p) == 2 || node_of[p] != usize::MAX {
            continue;
        }
        let mut stack = vec![p];
        node_of[p] = nodes;
        while let Some(q) = stack.pop() {
            for &d in &ring {
                let r = q.wrapping_add_signed(d);
                if mask.bits[r] && degree(r) != 2 && node_of[r] == usize::MAX {
                    node_of[r] = nodes;
                    stack.push(r);
                }
            }
        }
        nodes += 1;
    }
    // Edges: walks from a node pixel through path pixels to a node pixel (or back).
    let mut visited = vec![false; mask.bits.len()];
    let mut edges: Vec<(usize, usize, Vec<usize>)> = Vec::new();
    for &p in &pixels {
        if node_of[p] == usize::MAX {
            continue;
        }
        for &d in &ring {
            let q = p.wrapping_add_signed(d);
            if !mask.bits[q] || node_of[q] != usize::MAX || visited[q] {
                continue;
            }
            let mut path = vec![p, q];
            visited[q] = true;
            let (mut prev, mut at) = (p, q);
            let end = loop {
                let next = ring.iter().map(|&d| at.wrapping_add_signed(d)).find(|&r| {
                    r != prev && mask.bits[r] && (node_of[r] != usize::MAX || !visited[r])
                });
                let Some(next) = next else {
                    break None;
                };
                path.push(next);
                if node_of[next] != usize::MAX {
                    break Some(node_of[next]);
                }
                visited[next] = true;
                (prev, at) = (at, next);
            };
            edges.push((node_of[p], end.unwrap_or(node_of[p]), path));
        }
    }
    // Nodes with no path (isolated pixels, clusters alone) are single points: too short.
    let mut ends = vec![0usize; nodes];
    for (a, b, _) in &edges {
        ends[*a] += 1;
        ends[*b] += 1;
    }
    let mut used = vec![false; edges.len()];
    let mut by_length: Vec<usize> = (0..edges.len()).collect();
    by_length.sort_by_key(|&n| (edges[n].2.len(), n));
    for n in by_length {
        let (a, b, path) = &edges[n];
        let spur = (ends[*a] == 1 && ends[*b] >= 3) || (ends[*b] == 1 && ends[*a] >= 3);
        if a != b && spur && path.len() < spur_px {
            used[n] = true;
            ends[*a] -= 1;
            ends[*b] -= 1;
        }
    }
    // Then bridges: short paths between two branches (where two lines run close enough to
    // touch in the raster), so that each line runs on through its branch.
    let mut by_length: Vec<usize> = (0..edges.len()).filter(|&n| !used[n]).collect();
    by_length.sort_by_key(|&n| (edges[n].2.len(), n));
    for n in by_length {
        let (a, b, path) = &edges[n];
        if a != b && ends[*a] >= 3 && ends[*b] >= 3 && path.len() < spur_px {
            used[n] = true;
            ends[*a] -= 1;
            ends[*b] -= 1;
        }
    }
    let partner = continuations(&edges, &used, nodes, mask);
    let mut out = Vec::new();
    // Chains start at an end that nothing continues, then what is left are rings.
    let free = |n: usize, end: usize| !partner.contains_key(&(n, end));
    let starts = (0..edges.len())
        .filter(|&n| free(n, 0) || free(n, 1))
        .chain(0..edges.len());
    for first in starts.collect::<Vec<_>>() {
        if used[first] {
            continue;
        }
        used[first] = true;
        // Enter `first` at a free end (end 0: its `a` side, where its path starts).
        let first_in = usize::from(!free(first, 0) && free(first, 1));
        let oriented = |n: usize, enter: usize| -> Vec<usize> {
            let path = &edges[n].2;
            if enter == 0 {
                path.clone()
            } else {
                path.iter().rev().copied().collect()
            }
        };
        let mut chain = oriented(first, first_in);
        let (mut at, mut enter) = (first, first_in);
        let mut ring = false;
        while let Some(&(next, next_in)) = partner.get(&(at, 1 - enter)) {
            if (next, next_in) == (first, first_in) {
                ring = true;
                break;
            }
            if used[next] {
                break;
            }
            used[next] = true;
            let mut step = oriented(next, next_in);
            // The node's pixels between the two paths: join them straight.
            if chain.last() == step.first() {
                step.remove(0);
            }
            chain.extend(step);
            (at, enter) = (next, next_in);
        }
        if ring && chain.first() != chain.last() {
            chain.push(chain[0]);
        }
        out.push((chain, ring));
    }
    // Rings of path pixels alone (no node on them).
    for &p in &pixels {
        if node_of[p] != usize::MAX || visited[p] {
            continue;
        }
        let mut path = vec![p];
        visited[p] = true;
        let mut at = p;
        while let Some(next) = ring
            .iter()
            .map(|&d| at.wrapping_add_signed(d))
            .find(|&r| mask.bits[r] && !visited[r])
        {
            visited[next] = true;
            path.push(next);
            at = next;
        }
        path.push(p);
        out.push((path, true));
    }
    out.sort_by_key(|(path, _)| path.iter().copied().min());
    out
}

/// Pixels along a path over which its direction at a node is measured.
const DIRECTION_PX: usize = 10;
/// Two paths through a branch continue one another when their directions away from it are
/// within this of opposite (cosine of 35 degrees).
const STRAIGHT_COS: f64 = 0.82;

/// Which path end runs on into which through each node, keyed by `(edge, end)` (end 0 is where
/// the edge's path starts, 1 where it ends): at a node of two ends, the two; at a branch, the
/// most nearly straight pairs first while within [`STRAIGHT_COS`] of straight, the rest
/// ending there. Dropped edges (`used`) take no part.
fn continuations(
    edges: &[(usize, usize, Vec<usize>)],
    used: &[bool],
    nodes: usize,
    mask: &Mask,
) -> std::collections::HashMap<(usize, usize), (usize, usize)> {
    let mut at_node: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nodes];
    for (n, (a, b, _)) in edges.iter().enumerate() {
        if !used[n] {
            at_node[*a].push((n, 0));
            at_node[*b].push((n, 1));
        }
    }
    let direction = |(n, end): (usize, usize)| -> [f64; 2] {
        let path = &edges[n].2;
        let k = DIRECTION_PX.min(path.len() - 1);
        let (from, to) = if end == 0 {
            (path[0], path[k])
        } else {
            (path[path.len() - 1], path[path.len() - 1 - k])
        };
        let ((x0, y0), (x1, y1)) = (mask.xy(from), mask.xy(to));
        let (dx, dy) = (x1 as f64 - x0 as f64, y1 as f64 - y0 as f64);
        let len = dx.hypot(dy).max(1e-12);
        [dx / len, dy / len]
    };
    let mut partner = std::collections::HashMap::new();
    for here in at_node {
        if here.len() == 2 {
            partner.insert(here[0], here[1]);
            partner.insert(here[1], here[0]);
            continue;
        }
        let dirs: Vec<[f64; 2]> = here.iter().map(|&e| direction(e)).collect();
        let mut pairs = Vec::new();
        for i in 0..here.len() {
            for j in i + 1..here.len() {
                let cos = dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1];
                if cos < -STRAIGHT_COS {
                    pairs.push((cos, i, j));
                }
            }
        }
        pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut taken = vec![false; here.len()];
        for (_, i, j) in pairs {
            if !taken[i] && !taken[j] {
                taken[i] = true;
                taken[j] = true;
                partner.insert(here[i], here[j]);
                partner.insert(here[j], here[i]);
            }
        }
    }
    partner
}

/// The crossings: each component's convex hull.
fn crossings(
    mask: &Mask,
    plane: &[u8],
    grid: &Grid,
    params: &VectorizeParams,
    out: &mut Vec<VectorElement>,
) {
    let core_px = (params.crossing_neck_m / RES_M).round() as u32;
    for (pixels, outline) in crossing_outlines(&mask.bits, mask.stride, core_px) {
        let mut ring: Vec<[f64; 2]> = outline
            .iter()
            .map(|&p| {
                let (x, y) = mask.xy(p);
                grid.centre(x, y)
            })
            .collect();
        ring.push(ring[0]);
        let mut polygon = simplify(&ring, params.tolerance_m);
        polygon.pop();
        // Counter-clockwise in the map frame (the buffer's rows run along +y).
        if signed_area(&polygon) < 0.0 {
            polygon.reverse();
        }
        let polygon = inset(&polygon, params.crossing_inset_m);
        if area(&polygon) < params.min_area_m2 {
            continue;
        }
        out.push(VectorElement {
            class: ElementClass::PedCrossing,
            points_map_m: polygon,
            confidence: mean_value(pixels.iter().map(|&p| mask.xy(p)), plane, grid),
        });
    }
}

/// A counter-clockwise polygon moved inwards by `d_m` (each vertex along its corner's bisector,
/// so that every edge moves by `d_m`; the factor is capped at very sharp corners); a polygon
/// that would turn inside out comes back empty.
fn inset(poly: &[[f64; 2]], d_m: f64) -> Vec<[f64; 2]> {
    let n = poly.len();
    if n < 3 || d_m == 0.0 {
        return poly.to_vec();
    }
    let left_normal = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy).max(1e-12);
        [-dy / len, dx / len]
    };
    let out: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let (prev, p, next) = (poly[(i + n - 1) % n], poly[i], poly[(i + 1) % n]);
            let (n1, n2) = (left_normal(prev, p), left_normal(p, next));
            let k = d_m / (1.0 + n1[0] * n2[0] + n1[1] * n2[1]).max(0.25);
            [p[0] + (n1[0] + n2[0]) * k, p[1] + (n1[1] + n2[1]) * k]
        })
        .collect();
    if signed_area(&out) > 0.0 && signed_area(&out) < signed_area(poly) {
        out
    } else {
        Vec::new()
    }
}

fn mean_value(pixels: impl Iterator<Item = (usize, usize)>, plane: &[u8], grid: &Grid) -> f64 {
    let (mut sum, mut n) = (0u64, 0u64);
    for (x, y) in pixels {
        sum += u64::from(plane[y * grid.w + x]);
        n += 1;
    }
    if n == 0 {
        0.0
    } else {
        sum as f64 / n as f64 / 255.0
    }
}

fn length(points: &[[f64; 2]]) -> f64 {
    points
        .windows(2)
        .map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]))
        .sum()
}

/// Douglas-Peucker: the fewest of `points` (the ends kept) within `tolerance` of the line.
fn simplify(points: &[[f64; 2]], tolerance: f64) -> Vec<[f64; 2]> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    let mut stack = vec![(0, points.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (far, distance) = (a + 1..b)
            .map(|n| (n, point_segment_distance(points[n], points[a], points[b])))
            .fold((a, 0.0f64), |best, c| if c.1 > best.1 { c } else { best });
        if distance > tolerance {
            keep[far] = true;
            stack.push((a, far));
            stack.push((far, b));
        }
    }
    points
        .iter()
        .zip(keep)
        .filter_map(|(p, k)| k.then_some(*p))
        .collect()
}

fn area(polygon: &[[f64; 2]]) -> f64 {
    signed_area(polygon).abs()
}

/// Positive for a counter-clockwise polygon.
fn signed_area(polygon: &[[f64; 2]]) -> f64 {
    let n = polygon.len();
    if n < 3 {
        return 0.0;
    }
    let twice: f64 = (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    twice / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{rasterize_region, MapFrameElement};

    /// Vectorizes `elements` rasterized (value 255) over a region at the origin.
    fn round_trip(elements: &[MapFrameElement], w: u32, h: u32) -> Vec<VectorElement> {
        // As maps are made: the client's stroke.
        let bits = rasterize_region(elements, 0, 0, w, h, crate::DEFAULT_HALF_WIDTH_M).unwrap();
        let region: Vec<u8> = bits.iter().map(|&b| if b > 0 { 255 } else { 0 }).collect();
        vectorize_region(&region, 0, 0, w, h, &VectorizeParams::with_threshold(128)).unwrap()
    }

    fn of(class: ElementClass, out: &[VectorElement]) -> Vec<&VectorElement> {
        out.iter().filter(|e| e.class == class).collect()
    }

    fn near(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).hypot(a[1] - b[1]) <= tol
    }

    #[test]
    fn a_straight_divider_comes_back_as_one_two_point_line() {
        let line = MapFrameElement::new(ElementClass::Divider, vec![[3.0, 10.0], [40.0, 12.0]]);
        let out = round_trip(&[line], 160, 80);
        let lines = of(ElementClass::Divider, &out);
        assert_eq!(lines.len(), 1, "{out:?}");
        let pts = &lines[0].points_map_m;
        assert_eq!(pts.len(), 2, "{pts:?}");
        let (a, b) = (pts[0], pts[1]);
        let ends_ok = (near(a, [3.0, 10.0], 0.6) && near(b, [40.0, 12.0], 0.6))
            || (near(b, [3.0, 10.0], 0.6) && near(a, [40.0, 12.0], 0.6));
        assert!(ends_ok, "{pts:?}");
        assert!((lines[0].confidence - 1.0).abs() < 1e-9);
        assert!(of(ElementClass::PedCrossing, &out).is_empty());
    }

    #[test]
    fn a_bent_boundary_keeps_its_corner_and_a_ring_is_closed() {
        let bent = MapFrameElement::new(
            ElementClass::Boundary,
            vec![[5.0, 5.0], [25.0, 5.0], [25.0, 20.0]],
        );
        let ring = MapFrameElement::new(
            ElementClass::Divider,
            vec![
                [30.0, 5.0],
                [40.0, 5.0],
                [40.0, 15.0],
                [30.0, 15.0],
                [30.0, 5.0],
            ],
        );
        let out = round_trip(&[bent, ring], 160, 80);
        let bounds = of(ElementClass::Boundary, &out);
        assert_eq!(bounds.len(), 1, "{out:?}");
        let pts = &bounds[0].points_map_m;
        assert!(pts.iter().any(|&p| near(p, [25.0, 5.0], 0.8)), "{pts:?}");
        assert!(pts.len() <= 5, "{pts:?}");
        let rings = of(ElementClass::Divider, &out);
        assert_eq!(rings.len(), 1, "{out:?}");
        let r = &rings[0].points_map_m;
        assert_eq!(r.first(), r.last(), "{r:?}");
        assert!(length(r) > 36.0 && length(r) < 42.0, "{}", length(r));
    }

    #[test]
    fn a_crossing_comes_back_as_its_rectangle() {
        let crossing = MapFrameElement::new(
            ElementClass::PedCrossing,
            vec![[10.0, 10.0], [14.0, 10.0], [14.0, 20.0], [10.0, 20.0]],
        );
        let out = round_trip(&[crossing], 100, 100);
        let polys = of(ElementClass::PedCrossing, &out);
        assert_eq!(polys.len(), 1, "{out:?}");
        let hull = &polys[0].points_map_m;
        for corner in [[10.0, 10.0], [14.0, 10.0], [14.0, 20.0], [10.0, 20.0]] {
            assert!(
                hull.iter().any(|&p| near(p, corner, 0.5)),
                "{corner:?} in {hull:?}"
            );
        }
        let a = area(hull);
        assert!(a > 36.0 && a < 44.0, "{a}");
    }

    #[test]
    fn specks_are_left_out_and_the_output_is_deterministic() {
        let (w, h) = (50u32, 40u32);
        let mut region = vec![0u8; 3 * (w * h) as usize];
        region[5 * w as usize + 5] = 200; // one divider pixel
        region[(w * h) as usize + 10 * w as usize + 10] = 200; // one crossing pixel
        let params = VectorizeParams::with_threshold(128);
        assert!(vectorize_region(&region, 7, -3, w, h, &params)
            .unwrap()
            .is_empty());
        let line = MapFrameElement::new(ElementClass::Boundary, vec![[1.0, 1.0], [13.0, 9.0]]);
        let a = round_trip(std::slice::from_ref(&line), 60, 40);
        let b = round_trip(&[line], 60, 40);
        assert!(!a.is_empty());
        assert_eq!(a, b);
    }

    #[test]
    fn bad_input_is_refused() {
        let params = VectorizeParams::with_threshold(128);
        assert!(vectorize_region(&[0u8; 10], 0, 0, 2, 2, &params).is_err());
        let bad = VectorizeParams {
            tolerance_m: f64::NAN,
            ..params
        };
        assert!(vectorize_region(&[0u8; 12], 0, 0, 2, 2, &bad).is_err());
    }
}
