//! PNG pictures of a replay: IoU per class and mIoU over uploads (a line chart), and the final
//! map beside the GT raster (divider red, ped_crossing blue, boundary green, as the server's
//! tile pictures; uncovered pixels grey). Drawn on an RGB canvas with a 5 x 7 pixel font; no
//! plotting library.

use std::path::Path;

use hrmap_core::CHANNELS;

use crate::error::{CliError, Result};

/// One measurement of the map during a replay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Checkpoint {
    /// Uploads the server had applied.
    pub uploads: u64,
    /// Seconds since the drive started.
    pub elapsed_s: f64,
    /// Mean IoU.
    pub miou: f64,
    /// IoU per class (divider, ped_crossing, boundary).
    pub iou: [f64; CHANNELS],
}

/// An RGB canvas.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
const GRID: [u8; 3] = [225, 225, 225];
/// Divider, ped crossing, boundary.
const CLASS_COLORS: [[u8; 3]; CHANNELS] = [[220, 40, 40], [40, 70, 220], [30, 160, 60]];

/// 5 x 7 glyphs, one row per string, `#` lit.
fn glyph(c: char) -> [&'static str; 7] {
    match c.to_ascii_uppercase() {
        '0' => [
            " ### ", "#   #", "#  ##", "# # #", "##  #", "#   #", " ### ",
        ],
        '1' => [
            "  #  ", " ##  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### ",
        ],
        '2' => [
            " ### ", "#   #", "    #", "   # ", "  #  ", " #   ", "#####",
        ],
        '3' => [
            "#####", "   # ", "  #  ", "   # ", "    #", "#   #", " ### ",
        ],
        '4' => [
            "   # ", "  ## ", " # # ", "#  # ", "#####", "   # ", "   # ",
        ],
        '5' => [
            "#####", "#    ", "#### ", "    #", "    #", "#   #", " ### ",
        ],
        '6' => [
            "  ## ", " #   ", "#    ", "#### ", "#   #", "#   #", " ### ",
        ],
        '7' => [
            "#####", "    #", "   # ", "  #  ", " #   ", " #   ", " #   ",
        ],
        '8' => [
            " ### ", "#   #", "#   #", " ### ", "#   #", "#   #", " ### ",
        ],
        '9' => [
            " ### ", "#   #", "#   #", " ####", "    #", "   # ", " ##  ",
        ],
        '.' => [
            "     ", "     ", "     ", "     ", "     ", " ##  ", " ##  ",
        ],
        '_' => [
            "     ", "     ", "     ", "     ", "     ", "     ", "#####",
        ],
        'A' => [
            " ### ", "#   #", "#   #", "#####", "#   #", "#   #", "#   #",
        ],
        'B' => [
            "#### ", "#   #", "#   #", "#### ", "#   #", "#   #", "#### ",
        ],
        'C' => [
            " ### ", "#   #", "#    ", "#    ", "#    ", "#   #", " ### ",
        ],
        'D' => [
            "#### ", "#   #", "#   #", "#   #", "#   #", "#   #", "#### ",
        ],
        'E' => [
            "#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#####",
        ],
        'G' => [
            " ### ", "#   #", "#    ", "# ###", "#   #", "#   #", " ####",
        ],
        'I' => [
            " ### ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### ",
        ],
        'L' => [
            "#    ", "#    ", "#    ", "#    ", "#    ", "#    ", "#####",
        ],
        'M' => [
            "#   #", "## ##", "# # #", "# # #", "#   #", "#   #", "#   #",
        ],
        'N' => [
            "#   #", "#   #", "##  #", "# # #", "#  ##", "#   #", "#   #",
        ],
        'O' => [
            " ### ", "#   #", "#   #", "#   #", "#   #", "#   #", " ### ",
        ],
        'P' => [
            "#### ", "#   #", "#   #", "#### ", "#    ", "#    ", "#    ",
        ],
        'R' => [
            "#### ", "#   #", "#   #", "#### ", "# #  ", "#  # ", "#   #",
        ],
        'S' => [
            " ####", "#    ", "#    ", " ### ", "    #", "    #", "#### ",
        ],
        'T' => [
            "#####", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ",
        ],
        'U' => [
            "#   #", "#   #", "#   #", "#   #", "#   #", "#   #", " ### ",
        ],
        'V' => [
            "#   #", "#   #", "#   #", "#   #", "#   #", " # # ", "  #  ",
        ],
        'Y' => [
            "#   #", "#   #", " # # ", "  #  ", "  #  ", "  #  ", "  #  ",
        ],
        _ => ["     "; 7],
    }
}

impl Canvas {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: fill.repeat(width * height),
        }
    }

    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let o = (y as usize * self.width + x as usize) * 3;
            self.rgb[o..o + 3].copy_from_slice(&c);
        }
    }

    /// A line 2 pixels thick (Bresenham, doubled).
    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3], thick: bool) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            if thick {
                self.set(x + 1, y, c);
                self.set(x, y + 1, c);
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (n, ch) in s.chars().enumerate() {
            for (r, row) in glyph(ch).iter().enumerate() {
                for (k, b) in row.bytes().enumerate() {
                    if b == b'#' {
                        self.set(x + n as i64 * 6 + k as i64, y + r as i64, c);
                    }
                }
            }
        }
    }

    fn png(&self, path: &Path) -> Result<()> {
        let io = |e: std::io::Error| CliError::Io {
            path: path.display().to_string(),
            source: e,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let encoding = |e: png::EncodingError| CliError::Io {
            path: path.display().to_string(),
            source: std::io::Error::other(e),
        };
        let mut writer = enc.write_header().map_err(encoding)?;
        writer.write_image_data(&self.rgb).map_err(encoding)?;
        writer.finish().map_err(encoding)
    }
}

/// A named, coloured line of the chart.
type Series = (&'static str, [u8; 3], fn(&Checkpoint) -> f64);

/// Writes the chart of IoU per class (coloured) and mIoU (black) against uploads.
pub fn write_iou_chart(path: &Path, points: &[Checkpoint]) -> Result<()> {
    let (w, h) = (720usize, 420usize);
    let (left, right, top, bottom) = (50i64, 20i64, 40i64, 40i64);
    let mut c = Canvas::new(w, h, WHITE);
    let (pw, ph) = (w as i64 - left - right, h as i64 - top - bottom);
    let max_uploads = points.iter().map(|p| p.uploads).max().unwrap_or(0).max(1);
    let to_px = |uploads: u64, v: f64| {
        (
            left + (uploads as f64 / max_uploads as f64 * pw as f64).round() as i64,
            top + ph - (v.clamp(0.0, 1.0) * ph as f64).round() as i64,
        )
    };
    for tick in 0..=5 {
        let v = tick as f64 / 5.0;
        let (_, y) = to_px(0, v);
        c.line((left, y), (left + pw, y), GRID, false);
        c.text(8, y - 3, &format!("{v:.1}"), BLACK);
    }
    for tick in 0..=4u64 {
        let u = max_uploads * tick / 4;
        let (x, _) = to_px(u, 0.0);
        c.line((x, top), (x, top + ph), GRID, false);
        c.text(
            x - 3 * u.to_string().len() as i64,
            top + ph + 8,
            &u.to_string(),
            BLACK,
        );
    }
    c.line((left, top), (left, top + ph), BLACK, false);
    c.line((left, top + ph), (left + pw, top + ph), BLACK, false);
    c.text(left + pw / 2 - 21, h as i64 - 14, "UPLOADS", BLACK);
    let series: [Series; 4] = [
        ("DIVIDER", CLASS_COLORS[0], |p| p.iou[0]),
        ("PED_CROSSING", CLASS_COLORS[1], |p| p.iou[1]),
        ("BOUNDARY", CLASS_COLORS[2], |p| p.iou[2]),
        ("MIOU", BLACK, |p| p.miou),
    ];
    let mut legend_x = left;
    for (name, color, value) in &series {
        for pair in points.windows(2) {
            c.line(
                to_px(pair[0].uploads, value(&pair[0])),
                to_px(pair[1].uploads, value(&pair[1])),
                *color,
                true,
            );
        }
        if let [only] = points {
            let (x, y) = to_px(only.uploads, value(only));
            c.line((x - 2, y), (x + 2, y), *color, true);
        }
        c.line((legend_x, 18), (legend_x + 16, 18), *color, true);
        c.text(legend_x + 22, 15, name, BLACK);
        legend_x += 22 + 6 * name.len() as i64 + 24;
    }
    c.png(path)
}

/// Writes the map (values `> s_th`) beside the GT raster, both `[3, height, width]`, row 0 =
/// the lowest `j` (drawn at the bottom: north up). Large regions are shrunk by `max` over
/// square blocks to at most 1,600 pixels a side.
pub fn write_map_vs_gt(
    path: &Path,
    pred_values: &[u8],
    s_th: u8,
    gt: &[u8],
    covered: &[bool],
    width: usize,
    height: usize,
) -> Result<()> {
    let block = width.max(height).div_ceil(1600).max(1);
    let (bw, bh) = (width.div_ceil(block), height.div_ceil(block));
    let gap = 8;
    let mut c = Canvas::new(2 * bw + gap, bh + 16, WHITE);
    c.text(2, 3, "MAP", BLACK);
    c.text((bw + gap) as i64 + 2, 3, "GT", BLACK);
    let plane = width * height;
    for by in 0..bh {
        for bx in 0..bw {
            let (mut p, mut g, mut cov) = ([false; CHANNELS], [false; CHANNELS], false);
            for y in by * block..((by + 1) * block).min(height) {
                for x in bx * block..((bx + 1) * block).min(width) {
                    let i = y * width + x;
                    cov |= covered[i];
                    for k in 0..CHANNELS {
                        p[k] |= pred_values[k * plane + i] > s_th;
                        g[k] |= gt[k * plane + i] == 1;
                    }
                }
            }
            let color = |on: [bool; CHANNELS]| {
                if !cov {
                    return [128, 128, 128];
                }
                let mut rgb = [0u8; 3];
                for k in 0..CHANNELS {
                    if on[k] {
                        for (o, v) in rgb.iter_mut().zip(CLASS_COLORS[k]) {
                            *o = o.saturating_add(v);
                        }
                    }
                }
                rgb
            };
            let y = 16 + (bh - 1 - by) as i64;
            c.set(bx as i64, y, color(p));
            c.set((bw + gap + bx) as i64, y, color(g));
        }
    }
    c.png(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chart_and_the_map_are_valid_pngs() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<Checkpoint> = (0..5)
            .map(|n| Checkpoint {
                uploads: n * 10,
                elapsed_s: n as f64,
                miou: n as f64 / 5.0,
                iou: [0.1 * n as f64, 0.2 * n as f64, 0.15 * n as f64],
            })
            .collect();
        write_iou_chart(&dir.path().join("c.png"), &points).unwrap();
        let (w, h) = (30, 20);
        let mut pred = vec![0u8; 3 * w * h];
        let mut gt = vec![0u8; 3 * w * h];
        pred[5 * w + 7] = 200;
        gt[5 * w + 7] = 1;
        write_map_vs_gt(
            &dir.path().join("m.png"),
            &pred,
            127,
            &gt,
            &vec![true; w * h],
            w,
            h,
        )
        .unwrap();
        for (name, size) in [("c.png", (720, 420)), ("m.png", (68, 36))] {
            let decoder = png::Decoder::new(std::io::BufReader::new(
                std::fs::File::open(dir.path().join(name)).unwrap(),
            ));
            let reader = decoder.read_info().unwrap();
            assert_eq!((reader.info().width, reader.info().height), size);
        }
        // The divider pixel is red in both halves: map row 5 is image row 16 + 14.
        let decoder = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(dir.path().join("m.png")).unwrap(),
        ));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut buf).unwrap();
        let at = |x: usize, y: usize| &buf[(y * 68 + x) * 3..(y * 68 + x) * 3 + 3];
        assert_eq!(at(7, 30), &CLASS_COLORS[0]);
        assert_eq!(at(30 + 8 + 7, 30), &CLASS_COLORS[0]);
        assert_eq!(at(8, 30), &[0, 0, 0]);
    }
}
