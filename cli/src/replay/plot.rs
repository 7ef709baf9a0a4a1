//! PNG pictures of a replay, drawn with `plotters` (DejaVu Sans from the `dejavu` crate, so
//! no system font is needed): IoU per class and mIoU over uploads (a line chart), and the final
//! map beside the GT raster on axes in map metres (divider red, ped_crossing blue, boundary
//! green, as the server's tile pictures; uncovered pixels grey).

use std::path::Path;
use std::sync::Once;

use hrmap_core::{CHANNELS, RES_M};
use plotters::coord::Shift;
use plotters::prelude::*;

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

/// Class colours: divider, ped_crossing, boundary.
pub(super) const CLASS_COLORS: [[u8; 3]; CHANNELS] = [[220, 40, 40], [40, 70, 220], [30, 160, 60]];
pub(super) const CLASS_LABELS: [&str; CHANNELS] = ["divider", "ped_crossing", "boundary"];
const UNCOVERED: [u8; 3] = [128, 128, 128];
pub(super) const FONT: &str = "sans-serif";

pub(super) fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Registers the embedded font with plotters once.
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font; a failure would show as missing text only.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

pub(super) fn drawing_error<E: std::error::Error + Send + Sync>(path: &Path, e: E) -> CliError {
    CliError::BadFile {
        path: path.display().to_string(),
        reason: format!("cannot draw the picture: {e}"),
    }
}

/// Encodes an RGB buffer as a PNG file.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let io = |source| CliError::Io {
        path: path.display().to_string(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let encoding = |e: png::EncodingError| io(std::io::Error::other(e));
    let mut writer = enc.write_header().map_err(encoding)?;
    writer.write_image_data(rgb).map_err(encoding)?;
    writer.finish().map_err(encoding)
}

/// The chart's size, pixels.
pub const IOU_CHART_PX: (u32, u32) = (900, 520);

/// Writes the chart of IoU per class (coloured) and mIoU (black) against uploads applied.
pub fn write_iou_chart(path: &Path, points: &[Checkpoint]) -> Result<()> {
    register_font();
    let (w, h) = IOU_CHART_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw_iou_chart(&root, points).map_err(|e| drawing_error(path, e))?;
        root.present().map_err(|e| drawing_error(path, e))?;
    }
    write_png(path, w, h, &buf)
}

fn draw_iou_chart<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    points: &[Checkpoint],
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let max_uploads = points.iter().map(|p| p.uploads).max().unwrap_or(0).max(1);
    let mut chart = ChartBuilder::on(root)
        .caption("Map IoU against the ground truth", (FONT, 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(56)
        .build_cartesian_2d(0u64..max_uploads, 0.0f64..1.0)?;
    chart
        .configure_mesh()
        .x_desc("uploads applied")
        .y_desc("IoU")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .x_max_light_lines(2)
        .y_max_light_lines(2)
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;
    type Value = fn(&Checkpoint) -> f64;
    let series: [(&str, RGBColor, Value); 4] = [
        (CLASS_LABELS[0], rgb(CLASS_COLORS[0]), |p| p.iou[0]),
        (CLASS_LABELS[1], rgb(CLASS_COLORS[1]), |p| p.iou[1]),
        (CLASS_LABELS[2], rgb(CLASS_COLORS[2]), |p| p.iou[2]),
        ("mIoU", BLACK, |p| p.miou),
    ];
    for (name, color, value) in series {
        let style = color.stroke_width(if name == "mIoU" { 3 } else { 2 });
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.uploads, value(p).clamp(0.0, 1.0))),
                style,
            ))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        // A single measurement is a point, not a line.
        if let [only] = points {
            chart.draw_series(std::iter::once(Circle::new(
                (only.uploads, value(only).clamp(0.0, 1.0)),
                4,
                color.filled(),
            )))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// The final map and its ground truth over one region, for [`write_map_vs_gt`].
#[derive(Debug, Clone, Copy)]
pub struct MapPicture<'a> {
    /// The map's raw values `[3, height, width]`; a pixel shows a class when `> s_th`.
    pub values: &'a [u8],
    /// The map's threshold.
    pub s_th: u8,
    /// The GT raster `[3, height, width]`, 0/1.
    pub gt: &'a [u8],
    /// Pixels some vehicle saw, `[height, width]`.
    pub covered: &'a [bool],
    /// Columns.
    pub width: usize,
    /// Rows; row 0 is the lowest `y` (drawn at the bottom: north up).
    pub height: usize,
    /// Global pixel of row 0, column 0: `(i0, j0)`.
    pub origin_px: (i64, i64),
}

/// The largest panel drawn, pixels a side; larger regions are shrunk by `max` over square
/// blocks.
const MAX_PANEL_PX: usize = 1200;

/// Writes the map beside the GT raster, each on axes in map metres, with a class legend.
pub fn write_map_vs_gt(path: &Path, picture: &MapPicture<'_>) -> Result<()> {
    register_font();
    let plane = picture.width * picture.height;
    if plane == 0
        || picture.values.len() != CHANNELS * plane
        || picture.gt.len() != CHANNELS * plane
        || picture.covered.len() != plane
    {
        return Err(CliError::Config(format!(
            "map picture of {}x{} pixels with {} values, {} GT and {} covered entries",
            picture.width,
            picture.height,
            picture.values.len(),
            picture.gt.len(),
            picture.covered.len()
        )));
    }
    let block = picture
        .width
        .max(picture.height)
        .div_ceil(MAX_PANEL_PX)
        .max(1);
    let (bw, bh) = (
        picture.width.div_ceil(block),
        picture.height.div_ceil(block),
    );
    let blocks = shrink(picture, block, bw, bh);
    // Each panel shows the blocks at an integer scale, at least 360 pixels on its long side,
    // so that metres per pixel are the same along x and y.
    let scale = (360 / bw.max(bh)).max(1);
    let (pw, ph) = ((bw * scale) as u32, (bh * scale) as u32);
    let (left, right, top, bottom) = (72u32, 24u32, 64u32, 56u32);
    let half_w = left + pw + right;
    let (w, h) = (2 * half_w, top + ph + bottom);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let ranges = {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let ranges = draw_map_axes(&root, picture, (left, right, top, bottom))
            .map_err(|e| drawing_error(path, e))?;
        root.present().map_err(|e| drawing_error(path, e))?;
        ranges
    };
    // The rasters fill the plotting areas the axes framed (nearest-neighbour over the blocks).
    for ((xs, ys), rgb) in ranges.iter().zip(&blocks) {
        let (x_len, y_len) = ((xs.end - xs.start).max(1), (ys.end - ys.start).max(1));
        for py in ys.clone() {
            let by = ((py - ys.start) as usize * bh / y_len as usize).min(bh - 1);
            for px in xs.clone() {
                let bx = ((px - xs.start) as usize * bw / x_len as usize).min(bw - 1);
                let (Ok(x), Ok(y)) = (u32::try_from(px), u32::try_from(py)) else {
                    continue;
                };
                if x >= w || y >= h {
                    continue;
                }
                let at = ((y * w + x) * 3) as usize;
                let from = (by * bw + bx) * 3;
                buf[at..at + 3].copy_from_slice(&rgb[from..from + 3]);
            }
        }
    }
    write_png(path, w, h, &buf)
}

/// A plotting area's pixels: columns and rows of the backend.
type PixelRange = (std::ops::Range<i32>, std::ops::Range<i32>);

/// Draws the legend row, the two panels' titles and axes (x and y in map metres); returns the
/// plotting areas the rasters go in.
fn draw_map_axes<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    picture: &MapPicture<'_>,
    (left, right, top, bottom): (u32, u32, u32, u32),
) -> std::result::Result<Vec<PixelRange>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let label = (FONT, 14).into_font().color(&BLACK);
    let mut x = left as i32;
    let entries = CLASS_LABELS
        .iter()
        .zip(CLASS_COLORS)
        .chain([(&"driven, empty", [0, 0, 0]), (&"not driven", UNCOVERED)]);
    for (name, color) in entries {
        root.draw(&Rectangle::new(
            [(x, 10), (x + 14, 24)],
            rgb(color).filled(),
        ))?;
        root.draw(&Text::new(*name, (x + 20, 10), label.clone()))?;
        x += 20 + 9 * name.len() as i32 + 24;
    }
    let x0 = picture.origin_px.0 as f64 * RES_M;
    let y0 = picture.origin_px.1 as f64 * RES_M;
    let x1 = x0 + picture.width as f64 * RES_M;
    let y1 = y0 + picture.height as f64 * RES_M;
    let titles = [
        format!("Map (value > S_th = {})", picture.s_th),
        "Ground truth".to_owned(),
    ];
    let mut ranges = Vec::new();
    for (area, title) in root.split_evenly((1, 2)).iter().zip(titles) {
        area.draw(&Text::new(
            title,
            (left as i32, top as i32 - 28),
            (FONT, 18).into_font().color(&BLACK),
        ))?;
        let mut chart = ChartBuilder::on(area)
            .margin_top(top)
            .margin_right(right)
            .x_label_area_size(bottom)
            .y_label_area_size(left)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x (m, map frame)")
            .y_desc("y (m)")
            .x_labels(5)
            .y_labels(5)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        ranges.push(chart.plotting_area().get_pixel_range());
    }
    Ok(ranges)
}

/// The map and GT as RGB blocks `[bh, bw]` (row 0 at the top: north up).
fn shrink(picture: &MapPicture<'_>, block: usize, bw: usize, bh: usize) -> [Vec<u8>; 2] {
    let (width, height) = (picture.width, picture.height);
    let plane = width * height;
    let mut map_rgb = vec![0u8; bw * bh * 3];
    let mut gt_rgb = vec![0u8; bw * bh * 3];
    for by in 0..bh {
        for bx in 0..bw {
            let (mut p, mut g, mut cov) = ([false; CHANNELS], [false; CHANNELS], false);
            for y in by * block..((by + 1) * block).min(height) {
                for x in bx * block..((bx + 1) * block).min(width) {
                    let i = y * width + x;
                    cov |= picture.covered[i];
                    for k in 0..CHANNELS {
                        p[k] |= picture.values[k * plane + i] > picture.s_th;
                        g[k] |= picture.gt[k * plane + i] == 1;
                    }
                }
            }
            let color = |on: [bool; CHANNELS]| {
                if !cov {
                    return UNCOVERED;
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
            let at = ((bh - 1 - by) * bw + bx) * 3;
            map_rgb[at..at + 3].copy_from_slice(&color(p));
            gt_rgb[at..at + 3].copy_from_slice(&color(g));
        }
    }
    [map_rgb, gt_rgb]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    #[test]
    fn the_chart_has_the_class_colours_and_text() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<Checkpoint> = (0..5)
            .map(|n| Checkpoint {
                uploads: n * 10,
                elapsed_s: n as f64,
                miou: n as f64 / 5.0,
                iou: [0.1 * n as f64, 0.2 * n as f64, 0.15 * n as f64],
            })
            .collect();
        let path = dir.path().join("c.png");
        write_iou_chart(&path, &points).unwrap();
        let (w, h, buf) = decode(&path);
        assert_eq!((w, h), IOU_CHART_PX);
        let count = |c: [u8; 3]| buf.chunks_exact(3).filter(|p| *p == c).count();
        for c in CLASS_COLORS {
            assert!(count(c) > 30, "{c:?} drawn {} times", count(c));
        }
        // Text and axes: dark anti-aliased pixels that are not a class colour.
        let dark = buf
            .chunks_exact(3)
            .filter(|p| p.iter().all(|&v| v < 100))
            .count();
        assert!(dark > 2000, "{dark} dark pixels");
    }

    #[test]
    fn the_map_panels_show_the_rasters_north_up() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (30, 20);
        let mut values = vec![0u8; 3 * w * h];
        let mut gt = vec![0u8; 3 * w * h];
        // A divider in the map's lowest row and a boundary in the GT's top row.
        for x in 0..w {
            values[x] = 200;
            gt[2 * w * h + (h - 1) * w + x] = 1;
        }
        let picture = MapPicture {
            values: &values,
            s_th: 127,
            gt: &gt,
            covered: &vec![true; w * h],
            width: w,
            height: h,
            origin_px: (-100, 40),
        };
        let path = dir.path().join("m.png");
        write_map_vs_gt(&path, &picture).unwrap();
        let (iw, _ih, buf) = decode(&path);
        let rows_with = |c: [u8; 3], x_range: std::ops::Range<u32>| -> Vec<u32> {
            let mut rows: Vec<u32> = buf
                .chunks_exact(3)
                .enumerate()
                .filter(|(i, p)| *p == c && x_range.contains(&(*i as u32 % iw)))
                .map(|(i, _)| i as u32 / iw)
                .collect();
            rows.dedup();
            rows
        };
        let red = rows_with(CLASS_COLORS[0], 0..iw / 2);
        let green = rows_with(CLASS_COLORS[2], iw / 2..iw);
        assert!(!red.is_empty() && !green.is_empty());
        // Drawn at the bottom and at the top of the plotting areas (the legend row is above
        // both, at rows < 30).
        let red_panel: Vec<u32> = red.into_iter().filter(|&r| r > 30).collect();
        let green_panel: Vec<u32> = green.into_iter().filter(|&r| r > 30).collect();
        assert!(!red_panel.is_empty() && !green_panel.is_empty());
        assert!(red_panel.iter().min() > green_panel.iter().max());
        let bad = MapPicture {
            covered: &[true; 3],
            ..picture
        };
        assert!(write_map_vs_gt(&dir.path().join("bad.png"), &bad).is_err());
    }
}
