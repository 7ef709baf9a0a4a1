//! The picture of a few rendered frames with their ground truth drawn on them (projected
//! with each camera's `ego2img`): dividers orange, crossings blue, boundaries red. One row
//! per frame, the cameras side by side, each image enlarged to 256 pixels wide or shrunk to at most 400.

use std::path::Path;

use hrmap_core::{ElementClass, MapElement};
use hrmap_render::{Frame, Rig};

use crate::error::Result;
use crate::replay::write_png;

fn class_rgb(c: ElementClass) -> [u8; 3] {
    match c {
        ElementClass::Divider => [255, 150, 0],
        ElementClass::PedCrossing => [40, 120, 255],
        ElementClass::Boundary => [230, 30, 30],
    }
}

/// Writes `frames` (each with its ego-frame GT) as one PNG.
pub fn write_preview(path: &Path, rig: &Rig, frames: &[(Frame, Vec<MapElement>)]) -> Result<()> {
    let (n_cam, h, w) = rig.shape();
    // Small images enlarged to 256 pixels wide, large ones shrunk to at most 400.
    let (up, down) = ((256 / w).max(1), w.div_ceil(400).max(1));
    let (cw, ch) = (w * up / down, h * up / down);
    let scale = up as f64 / down as f64;
    let (pw, ph) = (cw * n_cam + 4 * (n_cam - 1), (ch + 4) * frames.len().max(1));
    let mut px = vec![255u8; pw * ph * 3];
    for (row, (frame, gt)) in frames.iter().enumerate() {
        for (k, cam) in rig.cameras.iter().enumerate() {
            let img = frame.camera(k);
            let (x0, y0) = (k * (cw + 4), row * (ch + 4));
            for y in 0..ch {
                for x in 0..cw {
                    let (sx, sy) = ((x * down / up).min(w - 1), (y * down / up).min(h - 1));
                    let o = ((y0 + y) * pw + x0 + x) * 3;
                    for c in 0..3 {
                        let v = img[c * h * w + sy * w + sx];
                        px[o + c] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
            // The ground truth, as dense dots along each polyline.
            for e in gt {
                let mut pts = e.points_ego_m.clone();
                if e.class.is_closed() {
                    pts.push(pts[0]);
                }
                for seg in pts.windows(2) {
                    let len = (seg[1][0] - seg[0][0]).hypot(seg[1][1] - seg[0][1]);
                    let steps = (len / 0.02).ceil().max(1.0) as usize;
                    for s in 0..=steps {
                        let t = s as f64 / steps as f64;
                        let p = [
                            seg[0][0] + (seg[1][0] - seg[0][0]) * t,
                            seg[0][1] + (seg[1][1] - seg[0][1]) * t,
                            0.0,
                        ];
                        let Some([u, v, _]) = cam.project(p) else {
                            continue;
                        };
                        if !cam.contains(u, v) {
                            continue;
                        }
                        let (x, y) = ((u * scale) as usize, (v * scale) as usize);
                        if x < cw && y < ch {
                            let o = ((y0 + y) * pw + x0 + x) * 3;
                            px[o..o + 3].copy_from_slice(&class_rgb(e.class));
                        }
                    }
                }
            }
        }
    }
    write_png(path, pw as u32, ph as u32, &px)
}
