//! The camera loop: for every sample of every pixel, the ray from the camera through it,
//! the first thing it meets (a vehicle box, the ground plane z = 0, or the sky), that
//! thing's colour under the frame's light, fog and shadows; then exposure, white balance and
//! sensor noise per pixel. A ground point drawn at pixel `(u, v)` is exactly the point
//! `ego2img` sends to `(u, v)` (pixel `i` covers `[i, i+1)`; samples sit at
//! `i + (k + 0.5) / supersample`).

use hrmap_core::Pose2;

use crate::look::Look;
use crate::noise::{hash2, mix64, NoiseTable, Rng};
use crate::occluders::{place_occluders, EgoBox, Face, Occluder};
use crate::rig::{Camera, Rig};
use crate::scene::Scene;
use crate::shade::Texture;

/// What changes from one frame to the next.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditions {
    /// Vehicles standing on the ground.
    pub occluders: Vec<Occluder>,
    /// Exposure gain.
    pub exposure: f64,
    /// Per-channel gain (white balance).
    pub white_balance: [f64; 3],
    /// Sensor noise standard deviation.
    pub noise_sigma: f64,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
    /// Fog visibility, metres (None: clear air, 800 m of haze).
    pub fog_visibility_m: Option<f64>,
    /// Night: headlights and street lights only.
    pub night: bool,
    /// Direct sun: the map-frame direction shadows fall in and their length per metre of
    /// height (None: overcast).
    pub sun: Option<([f64; 2], f64)>,
    /// Fraction of the ground in the shade of trees and buildings.
    pub shade: f64,
}

impl Conditions {
    /// Even light, no vehicle, no noise: what tests of geometry render with.
    pub fn clear() -> Self {
        Self {
            occluders: Vec::new(),
            exposure: 1.0,
            white_balance: [1.0; 3],
            noise_sigma: 0.0,
            noise_seed: 0,
            fog_visibility_m: None,
            night: false,
            sun: None,
            shade: 0.0,
        }
    }

    /// The conditions of the frame taken at `pose` drawn from the look with `frame_seed`.
    pub fn draw(scene: &Scene, look: &Look, pose: &Pose2, frame_seed: u64) -> Self {
        let mut rng = Rng::new(frame_seed);
        let pick =
            |rng: &mut Rng, (lo, hi): (f64, f64)| if hi > lo { rng.range(lo, hi) } else { lo };
        let exposure = pick(&mut rng, look.exposure);
        let wb = look.white_balance;
        let white_balance =
            [0, 1, 2].map(|_| 1.0 + if wb > 0.0 { rng.range(-wb, wb) } else { 0.0 });
        let noise_sigma = pick(&mut rng, look.noise_sigma);
        let noise_seed = rng.next_u64();
        let fog_visibility_m = rng
            .chance(look.fog)
            .then(|| pick(&mut rng, look.fog_visibility_m));
        let night = rng.chance(look.night);
        let sun = (!night && rng.chance(look.sun)).then(|| {
            let a = rng.range(0.0, std::f64::consts::TAU);
            ([a.cos(), a.sin()], rng.range(0.4, 2.0))
        });
        let shade = if sun.is_some() {
            pick(&mut rng, look.shade)
        } else {
            0.0
        };
        let occluders = place_occluders(scene, look, pose, &mut rng);
        Self {
            occluders,
            exposure,
            white_balance,
            noise_sigma,
            noise_seed,
            fog_visibility_m,
            night,
            sun,
            shade,
        }
    }
}

/// One frame's camera inputs, as the model contract takes them.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Cameras.
    pub num_cams: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Image width, pixels.
    pub width: usize,
    /// `[N_cam, 3, H, W]`, RGB in [0, 1].
    pub images: Vec<f32>,
    /// `[N_cam, 4, 4]` ego to pixel, row-major.
    pub ego2img: Vec<f32>,
}

impl Frame {
    /// The images as bytes (`round(255 v)`), same layout.
    pub fn images_u8(&self) -> Vec<u8> {
        self.images
            .iter()
            .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            .collect()
    }

    /// One camera's `[3, H, W]` image.
    pub fn camera(&self, k: usize) -> &[f32] {
        let n = 3 * self.height * self.width;
        &self.images[k * n..(k + 1) * n]
    }
}

const SKY_ZENITH: [f32; 3] = [0.36, 0.52, 0.82];
const SKY_HORIZON: [f32; 3] = [0.76, 0.80, 0.86];
const NIGHT_SKY: [f32; 3] = [0.02, 0.025, 0.05];
const FOG: [f32; 3] = [0.70, 0.72, 0.74];
const HAZE_M: f64 = 800.0;
/// Distance over which a pixel's centre reuses its neighbour's texture, metres.
const REUSE_M: f64 = 0.04;
/// Ground farther than this is drawn as horizon haze, metres.
const FAR_M: f64 = 600.0;

#[inline]
fn lerp(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

struct FrameLight<'a> {
    c: &'a Conditions,
    noise: &'a NoiseTable,
    /// The sun's shadow direction in the ego frame.
    shadow_ego: [f64; 2],
    fog_rgb: [f32; 3],
    visibility_m: f64,
}

impl FrameLight<'_> {
    /// Light falling on ego ground point `pe` (map point `pm`).
    #[inline]
    fn ground_light(
        &self,
        pe: [f64; 2],
        pm: [f64; 2],
        shaded: f64,
        boxes: &[EgoBox],
    ) -> (f64, bool) {
        if self.c.night {
            let mut l = 0.05;
            if pe[0] > 0.0 {
                let spread = pe[1] / (0.45 * pe[0] + 2.0);
                l += 1.3 * (-spread * spread).exp() / (1.0 + (pe[0] / 22.0).powi(2));
            }
            let pool = self.noise.at(9, pm[0] / 18.0, pm[1] / 18.0);
            if pool > 0.72 {
                l += (pool - 0.72) * 2.5;
            }
            return (l, false);
        }
        let Some((_, len)) = self.c.sun else {
            // Overcast: soft contact shadow under each vehicle.
            let dark = boxes.iter().any(|b| {
                (pe[0] - b.c[0]).abs() < b.radius_m + 0.3
                    && (pe[1] - b.c[1]).abs() < b.radius_m + 0.3
                    && b.shadows(pe, [0.0, 0.0], 0.3)
            });
            return if dark { (0.55, true) } else { (0.85, false) };
        };
        let l = 1.0 - 0.5 * shaded;
        for b in boxes {
            let reach = b.radius_m + len * b.height_m;
            if (pe[0] - b.c[0]).abs() > reach || (pe[1] - b.c[1]).abs() > reach {
                continue;
            }
            let s = [
                self.shadow_ego[0] * len * b.height_m,
                self.shadow_ego[1] * len * b.height_m,
            ];
            if b.shadows(pe, s, 0.0) {
                return (l * 0.5, true);
            }
        }
        (l, false)
    }

    /// How much of a pixel around map point `pm` is in the shade of trees and buildings
    /// (soft patches of 7 m; per pixel).
    #[inline]
    fn shaded(&self, pm: [f64; 2]) -> f64 {
        if self.c.shade <= 0.0 || self.c.sun.is_none() {
            return 0.0;
        }
        let n = self.noise.at(7, pm[0] / 7.0, pm[1] / 7.0);
        ((self.c.shade - n) / 0.04 + 0.5).clamp(0.0, 1.0)
    }

    /// The weight of the fog's colour at a range.
    #[inline]
    fn fog_amount(&self, range_m: f64) -> f32 {
        let x = (range_m / self.visibility_m) as f32;
        if x < 0.5 {
            // 1 - e^-x by its series (error below 3e-3 here; haze at city ranges).
            x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0)))
        } else {
            1.0 - (-x).exp()
        }
    }

    /// The sky along a ray of direction `d` and length `norm`.
    fn sky(&self, d: [f64; 3], norm: f64) -> [f32; 3] {
        if self.c.fog_visibility_m.is_some() {
            return self.fog_rgb;
        }
        if self.c.night {
            return NIGHT_SKY;
        }
        let e = (d[2] / norm).clamp(0.0, 1.0) as f32;
        lerp(SKY_HORIZON, SKY_ZENITH, e * (2.0 - e))
    }

    fn box_rgb(&self, b: &EgoBox, face: Face, hit: [f64; 3], boxes: &[EgoBox]) -> [f32; 3] {
        let z = hit[2];
        let h = b.height_m;
        let side = matches!(face, Face::Side(_));
        let mut rgb = if side && h < 2.2 && z > 0.55 * h && z < 0.92 * h {
            [0.07, 0.08, 0.10]
        } else if side && z < 0.32 {
            [0.03, 0.03, 0.03]
        } else {
            b.rgb
        };
        let k = match (face, self.c.sun) {
            (Face::Top, _) => 1.0,
            (Face::Side(n), Some(_)) => {
                // Towards the sun, ego frame: against the shadows.
                let t = [-self.shadow_ego[0], -self.shadow_ego[1]];
                0.55 + 0.45 * (n[0] * t[0] + n[1] * t[1]).max(0.0)
            }
            (Face::Side(_), None) => 0.7,
        };
        let light = if self.c.night {
            self.ground_light([hit[0], hit[1]], [0.0, 0.0], 0.0, boxes)
                .0
                * 0.8
        } else {
            k
        };
        rgb = rgb.map(|v| (f64::from(v) * light) as f32);
        rgb
    }
}

/// Renders one frame of `scene` seen by `rig` from the ego pose `pose` (map frame) under
/// `conditions`.
pub fn render(scene: &Scene, rig: &Rig, pose: &Pose2, conditions: &Conditions) -> Frame {
    render_threads(scene, rig, pose, conditions, 1)
}

/// [`render`] with the cameras shared among `threads` threads (the same bytes).
pub fn render_threads(
    scene: &Scene,
    rig: &Rig,
    pose: &Pose2,
    conditions: &Conditions,
    threads: usize,
) -> Frame {
    let (n, height, width) = rig.shape();
    let ss = rig.supersample.max(1);
    let boxes: Vec<EgoBox> = conditions
        .occluders
        .iter()
        .map(|o| EgoBox::new(o, pose))
        .collect();
    let (s, c) = pose.yaw_rad.sin_cos();
    let shadow_ego = conditions.sun.map_or([0.0, 0.0], |(d, _)| {
        [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
    });
    let light = FrameLight {
        c: conditions,
        noise: &scene.noise,
        shadow_ego,
        fog_rgb: if conditions.night {
            [0.04, 0.04, 0.05]
        } else {
            FOG
        },
        visibility_m: conditions.fog_visibility_m.unwrap_or(HAZE_M),
    };
    // Ground beyond FAR_M: the horizon's haze.
    let far_rgb = lerp(
        light.sky([1.0, 0.0, 0.0], 1.0),
        light.fog_rgb,
        light.fog_amount(FAR_M),
    );
    let mut images = vec![0.0f32; n * 3 * height * width];
    let plane = height * width;
    let draw = |k: usize, out: &mut [f32]| {
        let view = View::new(&rig.cameras[k], pose, &boxes);
        view.draw(scene, &light, far_rgb, ss, conditions, k, out);
    };
    let threads = threads.clamp(1, n.max(1));
    if threads == 1 {
        for (k, out) in images.chunks_mut(3 * plane).enumerate() {
            draw(k, out);
        }
    } else {
        let per = n.div_ceil(threads);
        std::thread::scope(|scope| {
            for (t, chunk) in images.chunks_mut(3 * plane * per).enumerate() {
                let draw = &draw;
                scope.spawn(move || {
                    for (j, out) in chunk.chunks_mut(3 * plane).enumerate() {
                        draw(t * per + j, out);
                    }
                });
            }
        });
    }
    Frame {
        num_cams: n,
        height,
        width,
        images,
        ego2img: rig.ego2img_f32(),
    }
}

/// A scene, rig and look bound together, drawing each frame's conditions from a seed.
#[derive(Debug, Clone)]
pub struct Renderer {
    /// The scene.
    pub scene: Scene,
    /// The cameras.
    pub rig: Rig,
    /// The look.
    pub look: Look,
    /// The seed the frames' conditions are drawn from.
    pub seed: u64,
    /// Threads a frame's cameras are shared among (1: the caller's thread only).
    pub threads: usize,
}

impl Renderer {
    /// The conditions of frame `key` (any number naming the frame: its index, its
    /// timestamp) at `pose`.
    pub fn conditions(&self, pose: &Pose2, key: u64) -> Conditions {
        Conditions::draw(&self.scene, &self.look, pose, hash2(self.seed, key))
    }

    /// Renders frame `key` at `pose`.
    pub fn frame(&self, pose: &Pose2, key: u64) -> Frame {
        let c = self.conditions(pose, key);
        render_threads(&self.scene, &self.rig, pose, &c, self.threads)
    }
}

/// One camera's view of a frame: its rays, and the boxes it may see with their pixel
/// rectangles.
struct View<'a> {
    cam: &'a Camera,
    axes: [[f64; 3]; 3],
    boxes: &'a [EgoBox],
    rects: Vec<[f64; 4]>,
    pose: &'a Pose2,
    cos_sin: (f64, f64),
    /// `(1 / fx, 1 / fy)`.
    inv_f: (f64, f64),
}

/// What a sample met.
struct Sample {
    /// Its colour before fog.
    rgb: [f32; 3],
    /// Fog applies (a box or the ground; not the sky).
    fogged: bool,
    /// Range to what it met, metres.
    range_m: f64,
    /// What it met (sky, a box, road, off-road, a crossing, in a shadow): pixels whose
    /// centre differs from a neighbour's straddle an edge and are supersampled.
    id: u32,
}

impl<'a> View<'a> {
    fn new(cam: &'a Camera, pose: &'a Pose2, boxes: &'a [EgoBox]) -> Self {
        // Each box's pixel rectangle in this camera.
        let empty = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let rects = boxes
            .iter()
            .map(|b| {
                let mut r = empty;
                let mut behind = 0;
                for p in b.corners() {
                    match cam.project(p) {
                        Some([u, v, _]) => {
                            r = [r[0].min(u), r[1].min(v), r[2].max(u), r[3].max(v)];
                        }
                        None => behind += 1,
                    }
                }
                match behind {
                    // Wholly in front: its corners bound its image.
                    0 => r,
                    // Wholly behind: it hides nothing from this camera.
                    8 => empty,
                    _ => [
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                        f64::INFINITY,
                    ],
                }
            })
            .collect();
        Self {
            cam,
            axes: cam.axes_ego(),
            boxes,
            rects,
            pose,
            cos_sin: pose.yaw_rad.sin_cos(),
            inv_f: (1.0 / cam.fx, 1.0 / cam.fy),
        }
    }

    /// The sample through pixel position `(u, v)`; `fp_div` divides the footprint (the
    /// samples per pixel along an axis); `tex` caches the pixel's texture and shade.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn sample(
        &self,
        scene: &Scene,
        light: &FrameLight<'_>,
        far_rgb: [f32; 3],
        (u, v): (f64, f64),
        row_boxes: &[usize],
        fp_div: f64,
        tex: &mut Option<(Texture, f64)>,
    ) -> Sample {
        let cam = self.cam;
        let [right, down, forward] = self.axes;
        let o = cam.position_ego_m;
        let (xr, yd) = ((u - cam.cx) * self.inv_f.0, (v - cam.cy) * self.inv_f.1);
        let d = [
            xr * right[0] + yd * down[0] + forward[0],
            xr * right[1] + yd * down[1] + forward[1],
            xr * right[2] + yd * down[2] + forward[2],
        ];
        let t_ground = if d[2] < -1e-9 {
            -o[2] / d[2]
        } else {
            f64::INFINITY
        };
        let mut hit: Option<(f64, usize, Face)> = None;
        for &b in row_boxes {
            let r = &self.rects[b];
            if u < r[0] || u > r[2] {
                continue;
            }
            if let Some((t, face)) = self.boxes[b].hit(o, d) {
                if t < t_ground && hit.is_none_or(|h| t < h.0) {
                    hit = Some((t, b, face));
                }
            }
        }
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if let Some((t, b, face)) = hit {
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            return Sample {
                rgb: light.box_rgb(&self.boxes[b], face, p, self.boxes),
                fogged: true,
                range_m: t * norm,
                id: 1 + b as u32,
            };
        }
        if !t_ground.is_finite() {
            return Sample {
                rgb: light.sky(d, norm),
                fogged: false,
                range_m: FAR_M,
                id: 0,
            };
        }
        let range_m = t_ground * norm;
        if range_m >= FAR_M {
            return Sample {
                rgb: far_rgb,
                fogged: false,
                range_m,
                id: 0,
            };
        }
        let pe = [o[0] + t_ground * d[0], o[1] + t_ground * d[1]];
        let (s, c) = self.cos_sin;
        let pm = [
            c * pe[0] - s * pe[1] + self.pose.x_m,
            s * pe[0] + c * pe[1] + self.pose.y_m,
        ];
        let fp_m = range_m * self.inv_f.0 * (norm / -d[2]).sqrt() / fp_div;
        // The pixel's texture: computed at its first ground sample, or carried over from the
        // pixel before where that one's centre lies within REUSE_M (the textures do not
        // change over a few centimetres).
        if let Some((t, _)) = tex {
            if fp_div == 1.0 && (t.at[0] - pm[0]).abs().max((t.at[1] - pm[1]).abs()) > REUSE_M {
                *tex = None;
            }
        }
        let (t, shaded) =
            tex.get_or_insert_with(|| (Texture::new(pm, fp_m * fp_div), light.shaded(pm)));
        let shaded = *shaded;
        let (g, kind) = scene.ground(pm, fp_m, t);
        let (l, shadow) = light.ground_light(pe, pm, shaded, self.boxes);
        let l = l as f32;
        Sample {
            rgb: [g[0] * l, g[1] * l, g[2] * l],
            fogged: true,
            range_m,
            id: 1000 + kind * 2 + u32::from(shadow),
        }
    }

    /// Boxes whose rectangle meets row `row`.
    fn row_boxes(&self, row: usize, width: usize, out: &mut Vec<usize>) {
        out.clear();
        out.extend((0..self.boxes.len()).filter(|&b| {
            let r = &self.rects[b];
            r[1] <= (row + 1) as f64 && r[3] >= row as f64 && r[0] < width as f64 && r[2] >= 0.0
        }));
    }

    /// Draws the camera's `[3, H, W]` image into `out`: every pixel's centre first, then
    /// `ss x ss` samples for each pixel whose centre differs in kind from a neighbour's;
    /// then exposure, white balance and noise.
    #[allow(clippy::too_many_arguments)]
    fn draw(
        &self,
        scene: &Scene,
        light: &FrameLight<'_>,
        far_rgb: [f32; 3],
        ss: usize,
        conditions: &Conditions,
        k: usize,
        out: &mut [f32],
    ) {
        let (height, width) = (self.cam.height, self.cam.width);
        let plane = height * width;
        let mut rgb = vec![[0.0f32; 3]; plane];
        let mut ids = vec![0u32; plane];
        let mut row_boxes = Vec::with_capacity(self.boxes.len());
        let finish = |s: &Sample, light: &FrameLight<'_>| -> [f32; 3] {
            if s.fogged {
                lerp(s.rgb, light.fog_rgb, light.fog_amount(s.range_m))
            } else {
                s.rgb
            }
        };
        for row in 0..height {
            self.row_boxes(row, width, &mut row_boxes);
            let mut tex = None;
            for col in 0..width {
                let uv = (col as f64 + 0.5, row as f64 + 0.5);
                let s = self.sample(scene, light, far_rgb, uv, &row_boxes, 1.0, &mut tex);
                rgb[row * width + col] = finish(&s, light);
                ids[row * width + col] = s.id;
            }
        }
        if ss > 1 {
            let inv = 1.0 / (ss * ss) as f32;
            for row in 0..height {
                self.row_boxes(row, width, &mut row_boxes);
                for col in 0..width {
                    let px = row * width + col;
                    let id = ids[px];
                    let edge = (col > 0 && ids[px - 1] != id)
                        || (col + 1 < width && ids[px + 1] != id)
                        || (row > 0 && ids[px - width] != id)
                        || (row + 1 < height && ids[px + width] != id);
                    if !edge {
                        continue;
                    }
                    let mut acc = [0.0f32; 3];
                    let mut tex = None;
                    for sy in 0..ss {
                        let v = row as f64 + (sy as f64 + 0.5) / ss as f64;
                        for sx in 0..ss {
                            let u = col as f64 + (sx as f64 + 0.5) / ss as f64;
                            let s = self.sample(
                                scene,
                                light,
                                far_rgb,
                                (u, v),
                                &row_boxes,
                                ss as f64,
                                &mut tex,
                            );
                            let c = finish(&s, light);
                            acc = [acc[0] + c[0], acc[1] + c[1], acc[2] + c[2]];
                        }
                    }
                    rgb[px] = acc.map(|a| a * inv);
                }
            }
        }
        let gain = conditions
            .white_balance
            .map(|w| (w * conditions.exposure) as f32);
        // Triangular noise of the given standard deviation: two 10-bit uniforms per channel
        // from one hash per pixel.
        let amplitude = (conditions.noise_sigma * 6f64.sqrt()) as f32;
        let base = (k * plane) as u64;
        for (px, c) in rgb.iter().enumerate() {
            let h = if amplitude > 0.0 {
                mix64(
                    conditions.noise_seed ^ (base + px as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
                )
            } else {
                0
            };
            for ch in 0..3 {
                let mut v = c[ch] * gain[ch];
                if amplitude > 0.0 {
                    let bits = h >> (ch * 20);
                    let (a, b) = ((bits & 1023) as f32, ((bits >> 10) & 1023) as f32);
                    v += ((a + b) / 1023.0 - 1.0) * amplitude;
                }
                out[ch * plane + px] = v.clamp(0.0, 1.0);
            }
        }
    }
}
