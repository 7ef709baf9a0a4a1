//! Camera rigs: pinhole cameras fixed to the ego frame (DESIGN.md: x forward, y left, z up,
//! metres), and the model contract's `ego2img` matrices they give
//! (`[u*d, v*d, d, 1] = ego2img @ [x, y, z, 1]`, `(u, v)` in pixels with pixel `i` covering
//! `[i, i+1)`, `d` the depth along the optical axis).
//!
//! Two rigs are named: `tiny` (the `tiny` model's two 70 degree cameras at 64 x 128, the
//! rig the vehicle client's `default_rig` builds) and `nuscenes` (six cameras at 480 x 800 in
//! nuScenes order, placed and aimed like the nuScenes vehicle's, for `nuscenes-r50`).

use crate::error::{RenderError, Result};

/// One pinhole camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Name (nuScenes channel names for the nuScenes rig).
    pub name: String,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels (the image centre is `width / 2`).
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Optical centre in the ego frame, metres.
    pub position_ego_m: [f64; 3],
    /// Heading of the optical axis, radians counter-clockwise from the ego's x axis.
    pub yaw_rad: f64,
    /// Downward tilt of the optical axis, radians (0: level).
    pub pitch_rad: f64,
}

/// A 4 x 4 matrix, row-major.
pub type Mat4 = [[f64; 4]; 4];

impl Camera {
    /// A level camera at `position_ego_m` looking along `yaw_rad` with a horizontal field of
    /// view of `hfov_deg`, principal point at the image centre.
    pub fn level(
        name: &str,
        (height, width): (usize, usize),
        hfov_deg: f64,
        position_ego_m: [f64; 3],
        yaw_rad: f64,
    ) -> Self {
        let f = (width as f64 / 2.0) / (hfov_deg / 2.0).to_radians().tan();
        Self {
            name: name.to_owned(),
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            position_ego_m,
            yaw_rad,
            pitch_rad: 0.0,
        }
    }

    /// The camera's axes in the ego frame: right, down, forward (the rows of its rotation).
    pub fn axes_ego(&self) -> [[f64; 3]; 3] {
        let (s, c) = self.yaw_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        let forward = [c * cp, s * cp, -sp];
        let right = [s, -c, 0.0];
        // down = forward x right.
        let down = [
            forward[1] * right[2] - forward[2] * right[1],
            forward[2] * right[0] - forward[0] * right[2],
            forward[0] * right[1] - forward[1] * right[0],
        ];
        [right, down, forward]
    }

    /// `cam_from_ego`: ego point to camera coordinates (x right, y down, z forward).
    pub fn cam_from_ego(&self) -> Mat4 {
        let r = self.axes_ego();
        let p = self.position_ego_m;
        let mut m = [[0.0; 4]; 4];
        for (row, axis) in m.iter_mut().zip(&r) {
            row[..3].copy_from_slice(axis);
            row[3] = -(axis[0] * p[0] + axis[1] * p[1] + axis[2] * p[2]);
        }
        m[3][3] = 1.0;
        m
    }

    /// The intrinsics as a 4 x 4 matrix.
    pub fn k4(&self) -> Mat4 {
        [
            [self.fx, 0.0, self.cx, 0.0],
            [0.0, self.fy, self.cy, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// `ego2img = K4 @ cam_from_ego`.
    pub fn ego2img(&self) -> Mat4 {
        let (k, e) = (self.k4(), self.cam_from_ego());
        let mut m = [[0.0; 4]; 4];
        for (r, row) in m.iter_mut().enumerate() {
            for (col, v) in row.iter_mut().enumerate() {
                *v = k[r].iter().zip(&e).map(|(a, er)| a * er[col]).sum();
            }
        }
        m
    }

    /// The pixel `(u, v)` and depth of an ego point, where it is in front of the camera
    /// (depth above 1 cm); it may fall outside the image.
    pub fn project(&self, p_ego: [f64; 3]) -> Option<[f64; 3]> {
        let m = self.ego2img();
        let h = |r: usize| m[r][0] * p_ego[0] + m[r][1] * p_ego[1] + m[r][2] * p_ego[2] + m[r][3];
        let d = h(2);
        (d > 0.01).then(|| [h(0) / d, h(1) / d, d])
    }

    /// Whether a pixel position lies in the image.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        (0.0..self.width as f64).contains(&u) && (0.0..self.height as f64).contains(&v)
    }
}

/// Cameras fixed to the ego, all of one image size (the model contract's `N_cam x H x W`).
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Name (`tiny`, `nuscenes`, or `ring:N:HxW`).
    pub name: String,
    /// The cameras, in the model's order.
    pub cameras: Vec<Camera>,
    /// Samples per pixel along each axis (2: four a pixel), on top of the analytic coverage
    /// of thin lines and stripes: 2 for images up to 256 x 256, 1 above (their pixels are
    /// small against the markings; the analytic coverage keeps lines from flickering).
    pub supersample: usize,
}

fn supersample_for(height: usize, width: usize) -> usize {
    if height * width <= 256 * 256 {
        2
    } else {
        1
    }
}

/// The names [`Rig::by_name`] knows.
pub const RIG_NAMES: [&str; 2] = ["tiny", "nuscenes"];

impl Rig {
    /// `n` level 70 degree cameras 1.5 m above the ego origin, evenly spread in yaw with the
    /// first looking forward (the vehicle client's `default_rig`).
    pub fn ring(n: usize, height: usize, width: usize) -> Self {
        let cameras = (0..n)
            .map(|i| {
                let yaw_rad = std::f64::consts::TAU * i as f64 / n as f64;
                Camera::level(
                    &format!("CAM_{i}"),
                    (height, width),
                    70.0,
                    [0.0, 0.0, 1.5],
                    yaw_rad,
                )
            })
            .collect();
        Self {
            name: format!("ring:{n}:{height}x{width}"),
            cameras,
            supersample: supersample_for(height, width),
        }
    }

    /// The `tiny` model's rig: two cameras (forward, backward), 64 x 128.
    pub fn tiny() -> Self {
        Self {
            name: "tiny".into(),
            ..Self::ring(2, 64, 128)
        }
    }

    /// Six cameras at 480 x 800 in nuScenes order (`CAM_FRONT, CAM_FRONT_RIGHT,
    /// CAM_FRONT_LEFT, CAM_BACK, CAM_BACK_LEFT, CAM_BACK_RIGHT`), placed and aimed like the
    /// nuScenes vehicle's (the 1600 x 900 images halved: focal 633 px, the back camera 400 px;
    /// the principal point at row 225, the 30 rows below it the padding to 480).
    pub fn nuscenes() -> Self {
        let cams: [(&str, [f64; 3], f64, f64); 6] = [
            ("CAM_FRONT", [1.70, 0.00, 1.51], 0.0, 633.0),
            ("CAM_FRONT_RIGHT", [1.55, -0.49, 1.50], -55.0, 633.0),
            ("CAM_FRONT_LEFT", [1.52, 0.49, 1.51], 55.0, 633.0),
            ("CAM_BACK", [0.03, 0.00, 1.57], 180.0, 400.0),
            ("CAM_BACK_LEFT", [1.04, 0.48, 1.56], 110.0, 633.0),
            ("CAM_BACK_RIGHT", [1.06, -0.47, 1.55], -110.0, 633.0),
        ];
        let cameras = cams
            .iter()
            .map(|&(name, position_ego_m, yaw_deg, f)| Camera {
                name: name.into(),
                width: 800,
                height: 480,
                fx: f,
                fy: f,
                cx: 400.0,
                cy: 225.0,
                position_ego_m,
                yaw_rad: yaw_deg.to_radians(),
                pitch_rad: 0.0,
            })
            .collect();
        Self {
            name: "nuscenes".into(),
            cameras,
            supersample: supersample_for(480, 800),
        }
    }

    /// A named rig: `tiny`, `nuscenes`, or `ring:N:HxW` (N level 70 degree cameras).
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "nuscenes" => Ok(Self::nuscenes()),
            other => parse_ring(other).ok_or_else(|| {
                RenderError::Config(format!(
                    "unknown rig '{other}' (expected {}, or ring:N:HxW)",
                    RIG_NAMES.join(", ")
                ))
            }),
        }
    }

    /// The named rig whose cameras match a model's `N_cam x H x W` (`tiny` for 2 x 64 x 128,
    /// `nuscenes` for 6 x 480 x 800), else a ring of `n` cameras of that size.
    pub fn for_model(n: usize, height: usize, width: usize) -> Self {
        [Self::tiny(), Self::nuscenes()]
            .into_iter()
            .find(|r| r.shape() == (n, height, width))
            .unwrap_or_else(|| Self::ring(n, height, width))
    }

    /// `(N_cam, H, W)`.
    pub fn shape(&self) -> (usize, usize, usize) {
        let c = &self.cameras[0];
        (self.cameras.len(), c.height, c.width)
    }

    /// Checks the rig against a model's `N_cam x H x W`, naming both when they differ.
    pub fn check_model(&self, n: usize, height: usize, width: usize) -> Result<()> {
        let (rn, rh, rw) = self.shape();
        if (rn, rh, rw) == (n, height, width) {
            return Ok(());
        }
        Err(RenderError::Config(format!(
            "rig '{}' has {rn} cameras of {rh} x {rw}; the model takes {n} cameras of \
             {height} x {width}",
            self.name
        )))
    }

    /// The fraction of the 60 x 30 m window's 0.3 m cells (DESIGN.md "Grids and frames")
    /// whose centre, on the ground, falls inside some camera's image: what the cameras can
    /// see at most (before occlusion). The rest is left to the map prior.
    pub fn window_coverage(&self) -> f64 {
        let (rows, cols) = (hrmap_core::LOCAL_ROWS, hrmap_core::LOCAL_COLS);
        let mut seen = 0usize;
        for r in 0..rows {
            for c in 0..cols {
                let (x, y) = (
                    hrmap_core::local_row_centre_x_m(r),
                    hrmap_core::local_col_centre_y_m(c),
                );
                if self.cameras.iter().any(|cam| {
                    cam.project([x, y, 0.0])
                        .is_some_and(|[u, v, _]| cam.contains(u, v))
                }) {
                    seen += 1;
                }
            }
        }
        seen as f64 / (rows * cols) as f64
    }

    /// Every camera's `ego2img`, `[N_cam, 4, 4]` row-major, as the model takes it.
    pub fn ego2img_f32(&self) -> Vec<f32> {
        self.cameras
            .iter()
            .flat_map(|c| c.ego2img().into_iter().flatten().map(|v| v as f32))
            .collect()
    }
}

fn parse_ring(s: &str) -> Option<Rig> {
    let rest = s.strip_prefix("ring:")?;
    let (n, size) = rest.split_once(':')?;
    let (h, w) = size.split_once('x')?;
    let (n, h, w): (usize, usize, usize) = (n.parse().ok()?, h.parse().ok()?, w.parse().ok()?);
    ((1..=12).contains(&n) && (8..=2048).contains(&h) && (8..=4096).contains(&w))
        .then(|| Rig::ring(n, h, w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_on_the_optical_axis_projects_to_the_principal_point() {
        for rig in [Rig::tiny(), Rig::nuscenes(), Rig::ring(6, 64, 128)] {
            for cam in &rig.cameras {
                let a = cam.axes_ego()[2];
                let c = cam.position_ego_m;
                let p = [c[0] + 10.0 * a[0], c[1] + 10.0 * a[1], c[2] + 10.0 * a[2]];
                let [u, v, d] = cam.project(p).unwrap();
                assert!((u - cam.cx).abs() < 1e-9 && (v - cam.cy).abs() < 1e-9);
                assert!((d - 10.0).abs() < 1e-9);
                let behind = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                assert!(cam.project(behind).is_none());
            }
        }
    }

    #[test]
    fn names_parse_and_bad_names_are_refused() {
        assert_eq!(Rig::by_name("tiny").unwrap().shape(), (2, 64, 128));
        assert_eq!(Rig::by_name("nuscenes").unwrap().shape(), (6, 480, 800));
        assert_eq!(Rig::by_name("ring:6:64x128").unwrap().shape(), (6, 64, 128));
        for bad in ["fisheye", "ring:0:64x128", "ring:6:64", ""] {
            let e = Rig::by_name(bad).unwrap_err().to_string();
            assert!(e.contains("unknown rig"), "{e}");
        }
        let e = Rig::tiny()
            .check_model(6, 480, 800)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("'tiny'") && e.contains("6 cameras of 480 x 800"),
            "{e}"
        );
        assert_eq!(Rig::for_model(6, 480, 800).name, "nuscenes");
        // The tiny rig sees about five eighths of the window; six cameras nearly all of it.
        let tiny = Rig::tiny().window_coverage();
        let six = Rig::ring(6, 64, 128).window_coverage();
        assert!((0.6..0.66).contains(&tiny), "{tiny}");
        assert!(six > 0.95, "{six}");
    }
}
