//! The outlines of ped crossings' pixels: each 8-connected component of the mask, split where
//! crossings only touch (their strokes meet at a neck), traced along its outer pixels
//! (Moore-neighbour tracing, clockwise in the buffer, from its first pixel in buffer order), as
//! buffer indices. Crossings that overlap stay one, as the ground truth unites them (MapTR's
//! `unary_union` of the crossings).

use super::vectorize::ring;

/// The crossings of a bordered binary buffer (`stride` wide, a one-pixel border of zeros),
/// each as `(pixels, outline)`, in the order of their first pixel. A component is split at its
/// necks first: its pixels farther than `core_px` (chessboard distance) from any pixel outside
/// the mask are its cores, each 8-connected set of cores seeds one crossing, and every pixel
/// joins the seed that reaches it first through the component (breadth first, seeds in buffer
/// order); a component with under two seeds stays whole. So crossings whose strokes merely
/// touch in the raster come apart, and crossings that overlap stay one. The outline starts at
/// the crossing's first pixel and does not repeat it; a lone pixel's outline is that pixel.
pub(crate) fn crossing_outlines(
    bits: &[bool],
    stride: usize,
    core_px: u32,
) -> Vec<(Vec<usize>, Vec<usize>)> {
    let ring = ring(stride);
    let dist = chessboard_distance(bits, stride);
    let mut label = vec![u32::MAX; bits.len()];
    let mut out = Vec::new();
    for start in 0..bits.len() {
        if !bits[start] || label[start] != u32::MAX {
            continue;
        }
        let mut component = vec![start];
        label[start] = 0;
        let mut i = 0;
        while i < component.len() {
            let q = component[i];
            i += 1;
            for &d in &ring {
                let r = q.wrapping_add_signed(d);
                if bits[r] && label[r] == u32::MAX {
                    label[r] = 0;
                    component.push(r);
                }
            }
        }
        component.sort_unstable();
        for piece in split_at_necks(&component, &dist, core_px, &ring, &mut label) {
            let outline = trace_pixels(&piece, stride);
            out.push((piece, outline));
        }
    }
    out.sort_by_key(|(p, _)| p[0]);
    out
}

/// A component split around its cores (one piece with under two). `label` holds 0 on the
/// component's pixels and is left so.
fn split_at_necks(
    component: &[usize],
    dist: &[u32],
    k: u32,
    ring: &[isize; 8],
    label: &mut [u32],
) -> Vec<Vec<usize>> {
    const UNSET: u32 = u32::MAX - 1;
    for &p in component {
        label[p] = UNSET;
    }
    let mut queue = std::collections::VecDeque::new();
    let mut seeds = 0u32;
    for &p in component {
        if dist[p] <= k || label[p] != UNSET {
            continue;
        }
        let mut stack = vec![p];
        label[p] = seeds;
        while let Some(q) = stack.pop() {
            queue.push_back(q);
            for &d in ring {
                let r = q.wrapping_add_signed(d);
                if label[r] == UNSET && dist[r] > k {
                    label[r] = seeds;
                    stack.push(r);
                }
            }
        }
        seeds += 1;
    }
    while let Some(q) = queue.pop_front() {
        for &d in ring {
            let r = q.wrapping_add_signed(d);
            if label[r] == UNSET {
                label[r] = label[q];
                queue.push_back(r);
            }
        }
    }
    let mut pieces = vec![Vec::new(); seeds.max(1) as usize];
    for &p in component {
        let l = if label[p] == UNSET || seeds < 2 {
            0
        } else {
            label[p]
        };
        pieces[l as usize].push(p);
        label[p] = 0;
    }
    pieces.sort_by_key(|g| g[0]);
    pieces
}

/// The outline of one 8-connected set of pixels (ascending buffer indices of a buffer `stride`
/// wide), traced in a bordered buffer of its bounding box alone.
fn trace_pixels(pixels: &[usize], stride: usize) -> Vec<usize> {
    let (x0, x1) = pixels
        .iter()
        .map(|&p| p % stride)
        .fold((usize::MAX, 0), |(a, b), x| (a.min(x), b.max(x)));
    let (y0, y1) = (pixels[0] / stride, pixels[pixels.len() - 1] / stride);
    let local_stride = x1 - x0 + 3;
    let mut local = vec![false; local_stride * (y1 - y0 + 3)];
    let to_local = |p: usize| (p / stride - y0 + 1) * local_stride + (p % stride - x0 + 1);
    for &p in pixels {
        local[to_local(p)] = true;
    }
    let ring = ring(local_stride);
    trace(&local, &ring, to_local(pixels[0]), pixels.len())
        .into_iter()
        .map(|q| (q / local_stride + y0 - 1) * stride + (q % local_stride + x0 - 1))
        .collect()
}

/// Per pixel: 0 outside the mask, else the chessboard distance to the nearest pixel outside
/// (two passes; the border of zeros bounds it).
fn chessboard_distance(bits: &[bool], stride: usize) -> Vec<u32> {
    let mut d: Vec<u32> = bits
        .iter()
        .map(|&b| if b { u32::MAX / 2 } else { 0 })
        .collect();
    let rows = bits.len() / stride;
    for y in 1..rows.saturating_sub(1) {
        for x in 1..stride - 1 {
            let p = y * stride + x;
            if d[p] > 0 {
                let m = d[p - 1]
                    .min(d[p - stride - 1])
                    .min(d[p - stride])
                    .min(d[p - stride + 1]);
                d[p] = d[p].min(m + 1);
            }
        }
    }
    for y in (1..rows.saturating_sub(1)).rev() {
        for x in (1..stride - 1).rev() {
            let p = y * stride + x;
            if d[p] > 0 {
                let m = d[p + 1]
                    .min(d[p + stride + 1])
                    .min(d[p + stride])
                    .min(d[p + stride - 1]);
                d[p] = d[p].min(m + 1);
            }
        }
    }
    d
}

/// Moore-neighbour tracing from `start`, whose west neighbour is empty (it is its component's
/// first pixel in buffer order). Stops when it would leave `start` the way it first did.
fn trace(bits: &[bool], ring: &[isize; 8], start: usize, size: usize) -> Vec<usize> {
    // `ring` runs clockwise from north; index 6 is west.
    let step = |b: usize, from: usize| -> Option<(usize, usize)> {
        (1..=8).map(|i| (from + i) % 8).find_map(|d| {
            let n = b.wrapping_add_signed(ring[d]);
            bits[n].then_some((n, d))
        })
    };
    let mut outline = vec![start];
    let Some((second, d0)) = step(start, 6) else {
        return outline;
    };
    let mut b = second;
    // Backtrack: the neighbour examined just before the move, seen from the pixel moved to.
    let back = |from_pixel: usize, d: usize, to_pixel: usize| -> usize {
        let p = from_pixel.wrapping_add_signed(ring[(d + 7) % 8]);
        (0..8)
            .find(|&k| to_pixel.wrapping_add_signed(ring[k]) == p)
            .unwrap_or((d + 4) % 8)
    };
    let mut from = back(start, d0, second);
    // Every outer pixel is entered at most four times (once per side it shows).
    for _ in 0..4 * size + 8 {
        if b == start {
            match step(b, from) {
                Some((n, _)) if n == second => break,
                _ => {}
            }
        }
        outline.push(b);
        let Some((n, nd)) = step(b, from) else {
            break;
        };
        from = back(b, nd, n);
        b = n;
    }
    outline
}

#[cfg(test)]
mod tests {
    use super::*;

    fn buffer(rows: &[&str]) -> (Vec<bool>, usize) {
        let stride = rows[0].len() + 2;
        let mut bits = vec![false; stride * (rows.len() + 2)];
        for (y, row) in rows.iter().enumerate() {
            for (x, c) in row.chars().enumerate() {
                bits[(y + 1) * stride + x + 1] = c == '#';
            }
        }
        (bits, stride)
    }

    #[test]
    fn a_block_is_traced_round_its_border_once() {
        let (bits, stride) = buffer(&["....", ".###", ".###", ".###"]);
        let out = crossing_outlines(&bits, stride, 2);
        assert_eq!(out.len(), 1);
        let (pixels, outline) = &out[0];
        assert_eq!(pixels.len(), 9);
        // The 8 border pixels, not the centre.
        assert_eq!(outline.len(), 8, "{outline:?}");
        let centre = 3 * stride + 3;
        assert!(!outline.contains(&centre));
    }

    #[test]
    fn blocks_touching_at_a_neck_come_apart_and_overlapping_ones_stay_one() {
        let (bits, stride) = buffer(&[
            "######.......",
            "######.......",
            "######.......",
            "######.......",
            "######.......",
            "#######......",
            "......#######",
            ".......######",
            ".......######",
            ".......######",
            ".......######",
            ".......######",
        ]);
        let out = crossing_outlines(&bits, stride, 2);
        assert_eq!(out.len(), 2, "{out:?}");
        assert_eq!(out.iter().map(|(p, _)| p.len()).sum::<usize>(), 74);
        let (bits, stride) = buffer(&["########", "########", "########", "########", "########"]);
        assert_eq!(crossing_outlines(&bits, stride, 1).len(), 1);
    }

    #[test]
    fn an_l_shape_keeps_its_notch_and_components_stay_apart() {
        let (bits, stride) = buffer(&["##....", "##....", "######", "######", "......", "##...."]);
        let out = crossing_outlines(&bits, stride, 2);
        assert_eq!(out.len(), 2);
        let (pixels, outline) = &out[0];
        assert_eq!(pixels.len(), 16);
        // Every pixel but the one inside the corner (row 2, column 1) is on the outline.
        let mut sorted = outline.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 15, "{outline:?}");
        assert!(!outline.contains(&(3 * stride + 2)));
        assert_eq!(out[1].1.len(), 2);
    }
}
