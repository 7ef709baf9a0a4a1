//! Occluders: vehicles as boxes standing on the ground (moving ones on the lanes, parked
//! ones along the curbs), the rays they stop and the shadows they cast.

use hrmap_core::Pose2;

use crate::look::Look;
use crate::noise::Rng;
use crate::scene::Scene;

/// A box on the ground.
#[derive(Debug, Clone, PartialEq)]
pub struct Occluder {
    /// Centre of its footprint, map metres.
    pub centre_map_m: [f64; 2],
    /// Heading, radians (map frame).
    pub yaw_rad: f64,
    /// Length, metres.
    pub length_m: f64,
    /// Width, metres.
    pub width_m: f64,
    /// Height, metres.
    pub height_m: f64,
    /// Body colour, linear RGB.
    pub rgb: [f32; 3],
}

/// An occluder in the ego frame, ready for ray tests.
#[derive(Debug, Clone)]
pub(crate) struct EgoBox {
    pub(crate) c: [f64; 2],
    pub(crate) cos: f64,
    pub(crate) sin: f64,
    pub(crate) half: [f64; 2],
    pub(crate) height_m: f64,
    pub(crate) rgb: [f32; 3],
    /// Half the footprint's diagonal, metres.
    pub(crate) radius_m: f64,
}

/// Which face a ray entered a box by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Face {
    /// Along its length (front or back): the normal, ego frame.
    Side([f64; 2]),
    /// The roof.
    Top,
}

impl EgoBox {
    pub(crate) fn new(o: &Occluder, pose: &Pose2) -> Self {
        let (x, y) = pose.map_to_ego(o.centre_map_m[0], o.centre_map_m[1]);
        let (sin, cos) = (o.yaw_rad - pose.yaw_rad).sin_cos();
        Self {
            c: [x, y],
            cos,
            sin,
            half: [o.length_m / 2.0, o.width_m / 2.0],
            height_m: o.height_m,
            rgb: o.rgb,
            radius_m: (o.length_m / 2.0).hypot(o.width_m / 2.0),
        }
    }

    /// The 8 corners, ego frame.
    pub(crate) fn corners(&self) -> [[f64; 3]; 8] {
        let mut out = [[0.0; 3]; 8];
        let mut k = 0;
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for z in [0.0, self.height_m] {
                    let (lx, ly) = (sx * self.half[0], sy * self.half[1]);
                    out[k] = [
                        self.c[0] + lx * self.cos - ly * self.sin,
                        self.c[1] + lx * self.sin + ly * self.cos,
                        z,
                    ];
                    k += 1;
                }
            }
        }
        out
    }

    fn to_local(&self, x: f64, y: f64) -> [f64; 2] {
        [x * self.cos + y * self.sin, -x * self.sin + y * self.cos]
    }

    /// Where the ray `o + t d` (ego frame) enters the box: `t` and the face, if it does at
    /// some `t > 0`.
    pub(crate) fn hit(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, Face)> {
        let lo = self.to_local(o[0] - self.c[0], o[1] - self.c[1]);
        let ld = self.to_local(d[0], d[1]);
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        let mut face = Face::Top;
        let mins = [-self.half[0], -self.half[1], 0.0];
        let maxs = [self.half[0], self.half[1], self.height_m];
        let (os, ds) = ([lo[0], lo[1], o[2]], [ld[0], ld[1], d[2]]);
        for axis in 0..3 {
            if ds[axis].abs() < 1e-12 {
                if os[axis] < mins[axis] || os[axis] > maxs[axis] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ds[axis];
            let (mut a, mut b) = ((mins[axis] - os[axis]) * inv, (maxs[axis] - os[axis]) * inv);
            let mut sign = -1.0;
            if a > b {
                std::mem::swap(&mut a, &mut b);
                sign = 1.0;
            }
            if a > t0 {
                t0 = a;
                face = match axis {
                    0 => Face::Side(self.normal_ego([sign, 0.0])),
                    1 => Face::Side(self.normal_ego([0.0, sign])),
                    _ => Face::Top,
                };
            }
            t1 = t1.min(b);
            if t0 > t1 {
                return None;
            }
        }
        (t0 > 0.0).then_some((t0, face))
    }

    fn normal_ego(&self, n: [f64; 2]) -> [f64; 2] {
        [
            n[0] * self.cos - n[1] * self.sin,
            n[0] * self.sin + n[1] * self.cos,
        ]
    }

    /// Whether ground point `p` (ego frame) is in the box's footprint grown by `grow_m` and
    /// swept along `shadow` (the sun's shadow of its top, ego frame).
    pub(crate) fn shadows(&self, p: [f64; 2], shadow: [f64; 2], grow_m: f64) -> bool {
        let lp = self.to_local(p[0] - self.c[0], p[1] - self.c[1]);
        let ls = self.to_local(shadow[0], shadow[1]);
        // p - lambda * shadow within the rectangle for some lambda in [0, 1].
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for axis in 0..2 {
            let h = self.half[axis] + grow_m;
            if ls[axis].abs() < 1e-12 {
                if lp[axis].abs() > h {
                    return false;
                }
                continue;
            }
            let (mut a, mut b) = ((lp[axis] - h) / ls[axis], (lp[axis] + h) / ls[axis]);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            lo = lo.max(a);
            hi = hi.min(b);
        }
        lo <= hi
    }
}

const PALETTE: [[f64; 3]; 8] = [
    [0.85, 0.85, 0.85],
    [0.06, 0.06, 0.07],
    [0.45, 0.46, 0.48],
    [0.65, 0.66, 0.68],
    [0.55, 0.08, 0.07],
    [0.10, 0.18, 0.45],
    [0.20, 0.30, 0.22],
    [0.70, 0.60, 0.40],
];

fn vehicle(rng: &mut Rng) -> (f64, f64, f64, [f32; 3]) {
    let c = PALETTE[rng.int(0, PALETTE.len() - 1)];
    let rgb = c.map(|v| (v * rng.range(0.85, 1.15)).clamp(0.0, 1.0) as f32);
    if rng.chance(0.15) {
        // A van or a truck.
        (
            rng.range(5.5, 10.0),
            rng.range(2.2, 2.5),
            rng.range(2.3, 3.3),
            rgb,
        )
    } else {
        (
            rng.range(4.0, 5.0),
            rng.range(1.75, 1.95),
            rng.range(1.4, 1.75),
            rgb,
        )
    }
}

/// Places the look's moving and parked vehicles around `pose`: moving ones 1.6-1.9 m beside
/// the painted lines (in a lane, either way), parked ones 1.2 m inside the curbs, none
/// within 7 m of the ego nor overlapping another.
pub fn place_occluders(scene: &Scene, look: &Look, pose: &Pose2, rng: &mut Rng) -> Vec<Occluder> {
    let ego = [pose.x_m, pose.y_m];
    let mut out: Vec<Occluder> = Vec::new();
    for (curb, (lo, hi)) in [(false, look.vehicles), (true, look.parked)] {
        let wanted = if hi > 0 { rng.int(lo, hi) } else { 0 };
        if wanted == 0 {
            continue;
        }
        let segments = scene.segments_near(ego, 45.0, curb);
        if segments.is_empty() {
            continue;
        }
        let mut tries = 0;
        let mut placed = 0;
        while placed < wanted && tries < wanted * 8 {
            tries += 1;
            let s = segments[rng.int(0, segments.len() - 1)];
            let t = rng.range(0.0, s.len_m);
            let normal = [-s.dir[1], s.dir[0]];
            let mut side = if rng.chance(0.5) { 1.0 } else { -1.0 };
            let offset = if curb { 1.2 } else { rng.range(1.6, 1.9) };
            let at = |side: f64| {
                [
                    s.a[0] + s.dir[0] * t + normal[0] * offset * side,
                    s.a[1] + s.dir[1] * t + normal[1] * offset * side,
                ]
            };
            if curb && !scene.on_road(at(side)) {
                side = -side;
            }
            let c = at(side);
            if !scene.on_road(c) || (c[0] - ego[0]).hypot(c[1] - ego[1]) < 7.0 {
                continue;
            }
            if out
                .iter()
                .any(|o| (o.centre_map_m[0] - c[0]).hypot(o.centre_map_m[1] - c[1]) < 6.5)
            {
                continue;
            }
            let (length_m, width_m, height_m, rgb) = vehicle(rng);
            let heading = s.dir[1].atan2(s.dir[0]);
            let reverse = if rng.chance(0.5) {
                std::f64::consts::PI
            } else {
                0.0
            };
            out.push(Occluder {
                centre_map_m: c,
                yaw_rad: heading + reverse + rng.range(-0.05, 0.05),
                length_m,
                width_m,
                height_m,
                rgb,
            });
            placed += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_at_a_box_hits_its_near_face() {
        let o = Occluder {
            centre_map_m: [10.0, 0.0],
            yaw_rad: 0.0,
            length_m: 4.0,
            width_m: 2.0,
            height_m: 1.5,
            rgb: [1.0; 3],
        };
        let b = EgoBox::new(&o, &Pose2::new(0.0, 0.0, 0.0).unwrap());
        let (t, face) = b.hit([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap();
        assert!((t - 8.0).abs() < 1e-9);
        assert_eq!(face, Face::Side([-1.0, 0.0]));
        assert!(b.hit([0.0, 0.0, 2.0], [1.0, 0.0, 0.0]).is_none());
        assert!(b.hit([0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]).is_none());
        assert!(b.shadows([12.5, 0.0], [1.0, 0.0], 0.0));
        assert!(!b.shadows([13.5, 0.0], [1.0, 0.0], 0.0));
        assert!(!b.shadows([7.5, 0.0], [1.0, 0.0], 0.0));
    }
}
