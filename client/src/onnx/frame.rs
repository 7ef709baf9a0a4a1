//! Camera frames as the model takes them: RGB images in `[0, 1]`, `[N_cam, 3, H, W]`, and the
//! ego-to-pixel matrices `[N_cam, 4, 4]` (row-major; `[u*d, v*d, d, 1] = M @ [x, y, z, 1]`).

use crate::error::{ClientError, Result};

/// One frame's camera inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Cameras.
    pub num_cams: usize,
    /// Image height and width, pixels.
    pub image_h: usize,
    /// Image width, pixels.
    pub image_w: usize,
    /// `[N_cam, 3, H, W]`, RGB in `[0, 1]` (the model normalizes them itself).
    pub images: Vec<f32>,
    /// `[N_cam, 4, 4]` ego frame (DESIGN.md) to pixel coordinates, row-major.
    pub ego2img: Vec<f32>,
}

impl CameraFrame {
    /// A frame from its parts; checks the lengths.
    pub fn new(
        num_cams: usize,
        image_h: usize,
        image_w: usize,
        images: Vec<f32>,
        ego2img: Vec<f32>,
    ) -> Result<Self> {
        let want = num_cams * 3 * image_h * image_w;
        if images.len() != want {
            return Err(ClientError::Config(format!(
                "{} image values for {num_cams} cameras of {image_h}x{image_w} (expected {want})",
                images.len()
            )));
        }
        if ego2img.len() != num_cams * 16 {
            return Err(ClientError::Config(format!(
                "{} calibration values for {num_cams} cameras (expected {})",
                ego2img.len(),
                num_cams * 16
            )));
        }
        if let Some(v) = images.iter().chain(&ego2img).find(|v| !v.is_finite()) {
            return Err(ClientError::Config(format!(
                "a camera input is not finite ({v})"
            )));
        }
        Ok(Self {
            num_cams,
            image_h,
            image_w,
            images,
            ego2img,
        })
    }

    /// Black images with the default rig's calibration ([`default_rig`]): what `hrmap infer`
    /// feeds when it has no images, so the prediction rests on the map priors alone.
    pub fn zeros(num_cams: usize, image_h: usize, image_w: usize) -> Self {
        Self {
            num_cams,
            image_h,
            image_w,
            images: vec![0.0; num_cams * 3 * image_h * image_w],
            ego2img: default_rig(num_cams, image_h, image_w),
        }
    }
}

/// `num_cams` pinhole cameras with a 70 degree horizontal field of view, 1.5 m above the ego
/// origin, evenly spread in yaw with the first looking forward (the rig `model/` uses for its
/// synthetic data), as `[N_cam, 4, 4]` ego-to-pixel matrices.
pub fn default_rig(num_cams: usize, image_h: usize, image_w: usize) -> Vec<f32> {
    let (w, h) = (image_w as f64, image_h as f64);
    let f = (w / 2.0) / (35f64.to_radians()).tan();
    let k4 = [
        [f, 0.0, w / 2.0, 0.0],
        [0.0, f, h / 2.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let mut out = Vec::with_capacity(num_cams * 16);
    for i in 0..num_cams {
        let yaw_rad = std::f64::consts::TAU * i as f64 / num_cams as f64;
        let (c, s) = (yaw_rad.cos(), yaw_rad.sin());
        // cam_from_ego: rows are the camera's x (right), y (down), z (forward) axes in the
        // ego frame; the camera sits 1.5 m above the ego origin.
        let height_m = 1.5;
        let cam_from_ego = [
            [s, -c, 0.0, 0.0],
            [0.0, 0.0, -1.0, height_m],
            [c, s, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        for row in &k4 {
            for col in 0..4 {
                let v: f64 = row.iter().zip(&cam_from_ego).map(|(a, e)| a * e[col]).sum();
                out.push(v as f32);
            }
        }
    }
    out
}
