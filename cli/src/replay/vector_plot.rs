//! `vectors.png`: a region's vector map over its raster and the ground truth, north up: the
//! map's pixels above `S_th` in pale class colours, the ground truth as wide grey lines, the
//! vectors as thin lines in the class colours (divider red, ped_crossing blue, boundary green)
//! with a dot at each vertex, and a 10 m scale bar.

use std::path::Path;

use hrmap_core::{ElementClass, MapFrameElement, VectorElement, RES_M};
use plotters::prelude::*;

use super::plot::{drawing_error, register_font, rgb, write_png, CLASS_COLORS, CLASS_LABELS, FONT};
use super::regions::Region;
use crate::error::Result;

/// Longest side of the picture's map area, pixels (a larger region is shown scaled down).
const MAX_SIDE_PX: usize = 1600;

/// What `vectors.png` shows.
pub struct VectorPicture<'a> {
    /// The region.
    pub region: &'a Region,
    /// Its map values, `[3, height, width]`.
    pub values: &'a [u8],
    /// The map's threshold.
    pub s_th: u8,
    /// Vectors, map metres (those outside the region fall off the picture).
    pub vectors: &'a [VectorElement],
    /// Ground truth, map metres (None: not drawn).
    pub gt: Option<&'a [MapFrameElement]>,
}

/// Writes `vectors.png` (see the module docs).
pub fn write_vector_picture(path: &Path, p: &VectorPicture<'_>) -> Result<()> {
    register_font();
    let (w, h) = (p.region.width as usize, p.region.height as usize);
    let scale = (w.max(h) as f64 / MAX_SIDE_PX as f64).max(1.0);
    let (pw, ph) = (
        (w as f64 / scale).ceil() as u32,
        (h as f64 / scale).ceil() as u32,
    );
    let (top, bottom) = (28u32, 24u32);
    let (width, height) = (pw.max(420), ph + top + bottom);
    let mut buf = vec![255u8; (width * height * 3) as usize];
    // The raster, pale: each picture pixel shows the classes above S_th under its centre.
    let plane = w * h;
    for py in 0..ph as usize {
        let y = h - 1 - ((py as f64 + 0.5) * scale) as usize;
        for px in 0..pw as usize {
            let x = ((px as f64 + 0.5) * scale) as usize;
            if x >= w {
                continue;
            }
            let mut c = [255u8; 3];
            for (k, colour) in CLASS_COLORS.iter().enumerate() {
                if p.values[k * plane + y * w + x] > p.s_th {
                    for (ci, cc) in c.iter_mut().zip(colour) {
                        *ci = (*ci as u16 * 2 / 3 + *cc as u16 / 3).min(255) as u8;
                    }
                }
            }
            let at = (((py as u32 + top) * width + px as u32) * 3) as usize;
            buf[at..at + 3].copy_from_slice(&c);
        }
    }
    let to_px = |q: &[f64; 2]| -> (i32, i32) {
        let x = (q[0] / RES_M - p.region.i0 as f64) / scale;
        let y = (q[1] / RES_M - p.region.j0 as f64) / scale;
        (
            x.round() as i32,
            (f64::from(ph) - y).round() as i32 + top as i32,
        )
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let err = |e| drawing_error(path, e);
        if let Some(gt) = p.gt {
            let grey = RGBColor(150, 150, 150).stroke_width(4);
            for e in gt {
                let mut pts: Vec<(i32, i32)> = e.points_map_m.iter().map(to_px).collect();
                if e.class == ElementClass::PedCrossing {
                    pts.push(pts[0]);
                }
                root.draw(&PathElement::new(pts, grey)).map_err(err)?;
            }
        }
        // Only the region's own vectors (a replay's regions are vectorized apart, so each
        // element lies in one of them).
        let (x0, y0) = (p.region.i0 as f64 * RES_M, p.region.j0 as f64 * RES_M);
        let (x1, y1) = (x0 + w as f64 * RES_M, y0 + h as f64 * RES_M);
        let inside = |q: &[f64; 2]| q[0] >= x0 && q[0] <= x1 && q[1] >= y0 && q[1] <= y1;
        for e in p
            .vectors
            .iter()
            .filter(|e| e.points_map_m.iter().any(inside))
        {
            let colour = rgb(CLASS_COLORS[e.class.channel()]);
            let mut pts: Vec<(i32, i32)> = e.points_map_m.iter().map(to_px).collect();
            for &q in &pts {
                root.draw(&Circle::new(q, 2, colour.filled()))
                    .map_err(err)?;
            }
            if e.class == ElementClass::PedCrossing {
                pts.push(pts[0]);
            }
            root.draw(&PathElement::new(pts, colour.stroke_width(1)))
                .map_err(err)?;
        }
        // Legend and a 10 m scale bar.
        let text = (FONT, 14).into_font().color(&BLACK);
        let mut x = 8;
        for (k, label) in CLASS_LABELS.iter().enumerate() {
            root.draw(&Rectangle::new(
                [(x, 8), (x + 12, 20)],
                rgb(CLASS_COLORS[k]).filled(),
            ))
            .map_err(err)?;
            root.draw(&Text::new(label.to_string(), (x + 16, 7), text.clone()))
                .map_err(err)?;
            x += 24 + 8 * label.len() as i32;
        }
        root.draw(&Text::new("GT".to_string(), (x + 22, 7), text.clone()))
            .map_err(err)?;
        root.draw(&PathElement::new(
            vec![(x, 14), (x + 18, 14)],
            RGBColor(150, 150, 150).stroke_width(4),
        ))
        .map_err(err)?;
        let bar = (10.0 / RES_M / scale).round() as i32;
        let y = (height - 12) as i32;
        root.draw(&PathElement::new(
            vec![(8, y), (8 + bar, y)],
            BLACK.stroke_width(2),
        ))
        .map_err(err)?;
        root.draw(&Text::new("10 m".to_string(), (14 + bar, y - 8), text))
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    write_png(path, width, height, &buf)
}
