//! The colour of the ground at a map point, before lighting: road or off-road surface,
//! then the curbs, painted lines and zebra stripes over it, each with its coverage of the
//! sample's footprint (so lines thinner than a pixel fade instead of flickering).

use crate::noise::{fast_floor, hash2, unit};
use crate::scene::Scene;

/// The surface colours of one pixel, computed when a sample first needs them.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Texture {
    /// The pixel centre's ground point, map metres.
    pub(crate) at: [f64; 2],
    /// Its footprint, metres.
    pub(crate) fp_m: f64,
    /// Asphalt.
    pub(crate) road: Option<[f32; 3]>,
    /// Sidewalk or grass.
    pub(crate) off_road: Option<[f32; 3]>,
}

impl Texture {
    /// Nothing computed yet, for the pixel whose centre sees `at`.
    pub(crate) fn new(at: [f64; 2], fp_m: f64) -> Self {
        Self {
            at,
            fp_m,
            road: None,
            off_road: None,
        }
    }
}

/// The part of `[centre - half, centre + half]` inside `[lo, hi]`, as a fraction.
#[inline]
fn overlap(centre: f64, half: f64, lo: f64, hi: f64) -> f64 {
    let a = (centre - half).max(lo);
    let b = (centre + half).min(hi);
    ((b - a) / (2.0 * half)).clamp(0.0, 1.0)
}

#[inline]
fn mix(a: [f32; 3], b: [f32; 3], t: f64) -> [f32; 3] {
    let t = t as f32;
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale(a: [f32; 3], k: f64) -> [f32; 3] {
    let k = k as f32;
    [a[0] * k, a[1] * k, a[2] * k]
}

fn point_in_polygon(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
        {
            inside = !inside;
        }
        j = i;
    }
    inside
}

impl Scene {
    /// The road's and the off-road's colour at a pixel's centre `p` (footprint `fp_m`),
    /// computed once per pixel and only where a sample needs it: the textures vary over
    /// decimetres, the geometry the samples resolve over centimetres.
    #[inline]
    fn textured(&self, tex: &mut Texture, road: bool) -> [f32; 3] {
        let slot = if road {
            &mut tex.road
        } else {
            &mut tex.off_road
        };
        if let Some(rgb) = *slot {
            return rgb;
        }
        let (s, n, p) = (&self.surfaces, &self.noise, tex.at);
        // Grain finer than the footprint averages out.
        let fine = |layer: u32, f: f64| {
            if tex.fp_m * f > 1.0 {
                0.5
            } else {
                n.at(layer, p[0] * f, p[1] * f)
            }
        };
        let rgb = if road {
            // Patches of darker and lighter asphalt (5 m), grain (0.3 m).
            let k = 0.82 + 0.26 * n.at(0, p[0] * 0.2, p[1] * 0.2) + 0.12 * fine(1, 3.3);
            scale(s.asphalt, k)
        } else if n.at(2, p[0] * 0.05, p[1] * 0.05) < s.grass_fraction {
            scale(s.grass, 0.75 + 0.45 * fine(3, 2.0))
        } else {
            scale(s.concrete, 0.9 + 0.15 * n.at(4, p[0] * 0.7, p[1] * 0.7))
        };
        *slot = Some(rgb);
        rgb
    }

    /// The ground's colour at map point `p` for a sample whose footprint is `fp_m` wide.
    /// Also returns the kind of ground: 0 road, 1 off-road, 2 + k inside crossing `k`.
    pub(crate) fn ground(&self, p: [f64; 2], fp_m: f64, tex: &mut Texture) -> ([f32; 3], u32) {
        let Some(cell) = self.grid.cell_of(p[0], p[1]) else {
            let road = !self.has_drivable;
            return (self.textured(tex, road), u32::from(!road));
        };
        let mut kind = 0;
        let road = !self.has_drivable || self.winding_in(cell, p) != 0;
        let mut rgb = if road {
            self.textured(tex, true)
        } else {
            kind = 1;
            let off_road = self.textured(tex, false);
            // Sidewalk slabs with dark joints every 1.5 m (drawn per sample: they are thin).
            let (x, y) = (p[0] / 1.5, p[1] / 1.5);
            let (fx, fy) = (x - fast_floor(x), y - fast_floor(y));
            let joint = fx.min(1.0 - fx).min(fy.min(1.0 - fy)) < 0.015;
            if joint && off_road[1] < off_road[0] * 1.2 {
                scale(off_road, 0.7)
            } else {
                off_road
            }
        };
        let half_fp = (fp_m / 2.0).max(1e-4);
        for &k in self.segment_buckets.get(cell) {
            let seg = &self.segments[k as usize];
            let st = &self.strokes[seg.stroke as usize];
            let (vx, vy) = (p[0] - seg.a[0], p[1] - seg.a[1]);
            let t = (vx * seg.dir[0] + vy * seg.dir[1]).clamp(0.0, seg.len_m);
            let (qx, qy) = (seg.a[0] + seg.dir[0] * t, seg.a[1] + seg.dir[1] * t);
            let (ex, ey) = (p[0] - qx, p[1] - qy);
            let d = (ex * ex + ey * ey).sqrt();
            if d >= st.half_width_m + half_fp {
                continue;
            }
            let mut cov = overlap(d, half_fp, -st.half_width_m, st.half_width_m);
            let s = seg.s0_m + t;
            if let Some((on, period, phase)) = st.dash {
                let x = (s + phase).rem_euclid(period);
                cov *= overlap(x, half_fp, 0.0, on) + overlap(x, half_fp, period, period + on);
            }
            if st.wear > 0.0 {
                // Pieces of about a metre, each worn away with probability `wear`.
                let piece = fast_floor((s + unit(st.seed) * 7.0) / 0.9) as i64;
                if unit(hash2(st.seed, piece as u64)) < st.wear {
                    cov *= 0.15;
                }
            }
            if cov <= 0.0 {
                continue;
            }
            let paint = if st.fade > 0.0 {
                let f = st.fade
                    * self
                        .noise
                        .at(5 + (st.seed & 7) as u32, s * 0.7, (p[0] + p[1]) * 4.0);
                mix(st.rgb, rgb, f)
            } else {
                st.rgb
            };
            rgb = mix(rgb, paint, cov);
        }
        for &k in self.crossing_buckets.get(cell) {
            let c = &self.crossings[k as usize];
            let b = &c.bbox;
            if p[0] < b[0]
                || p[0] > b[2]
                || p[1] < b[1]
                || p[1] > b[3]
                || !point_in_polygon(p, &c.polygon)
            {
                continue;
            }
            kind = 2 + k;
            let along = (p[0] - c.origin[0]) * c.axis[0] + (p[1] - c.origin[1]) * c.axis[1];
            let x = along.rem_euclid(c.period_m);
            let mut cov = overlap(x, half_fp, 0.0, c.bar_m)
                + overlap(x, half_fp, c.period_m, c.period_m + c.bar_m);
            let stripe = fast_floor(along / c.period_m) as i64;
            if c.wear > 0.0 {
                let n = self
                    .noise
                    .at(13, along * 1.3, (c.seed & 255) as f64 + stripe as f64 * 3.7);
                cov *= 1.0 - c.wear * 1.6 * n;
            }
            rgb = mix(rgb, [0.86, 0.86, 0.84], cov.clamp(0.0, 1.0));
        }
        (rgb, kind)
    }
}
