//! The regions a replay measures: the trajectories' windows grouped into rectangles of
//! global pixels (trajectories whose boxes overlap share one; a rectangle larger than one
//! region request is cut into bands of rows), each with its GT raster (the client's
//! rasterization rule on the map-frame GT) and the pixels some window covered; and the
//! measurement of the server's map over them.

use hrmap_core::{rasterize_region, Pose2, DEFAULT_HALF_WIDTH_M, MAX_REGION_PIXELS, RES_M};

use super::metrics::{covered, IouCounts, MapIou};
use crate::error::{CliError, Result};
use hrmap_client::MapConnection;
use hrmap_core::MapFrameElement;

/// How far beyond a pose its window can reach, metres (the window's circumradius is 33.6 m).
const REACH_M: f64 = 35.0;
/// The largest region measured, pixels (3 bytes each for the GT, 3 for the map, 1 for the
/// coverage): 100 M pixels is 9 x 9 km at 0.3 m, a whole nuScenes location such as Boston
/// Seaport (2.9 x 2.0 km with its windows), in about 700 MB.
const MAX_REGION_AREA_PX: u64 = 100_000_000;

/// One measured rectangle.
#[derive(Debug, Clone)]
pub struct Region {
    /// First global column.
    pub i0: i64,
    /// First global row.
    pub j0: i64,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// GT raster `[3, height, width]`, 0/1.
    pub gt: Vec<u8>,
    /// Covered pixels `[height, width]`.
    pub covered: Vec<bool>,
}

impl Region {
    /// Pixels covered.
    pub fn covered_count(&self) -> usize {
        self.covered.iter().filter(|&&c| c).count()
    }
}

type Bbox = (f64, f64, f64, f64);

fn bbox(poses: &[Pose2]) -> Bbox {
    poses.iter().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), p| (a.min(p.x_m), b.max(p.x_m), c.min(p.y_m), d.max(p.y_m)),
    )
}

fn overlap(a: &Bbox, b: &Bbox) -> bool {
    a.0 - REACH_M <= b.1 + REACH_M
        && b.0 - REACH_M <= a.1 + REACH_M
        && a.2 - REACH_M <= b.3 + REACH_M
        && b.2 - REACH_M <= a.3 + REACH_M
}

/// Groups the trajectories (poses each) into regions and rasterizes their GT.
pub fn regions(trajectories: &[Vec<Pose2>], elements: &[MapFrameElement]) -> Result<Vec<Region>> {
    // Union of overlapping boxes until none overlap.
    let mut groups: Vec<(Bbox, Vec<usize>)> = trajectories
        .iter()
        .enumerate()
        .filter(|(_, t)| !t.is_empty())
        .map(|(i, t)| (bbox(t), vec![i]))
        .collect();
    loop {
        let mut merged = false;
        'outer: for a in 0..groups.len() {
            for b in a + 1..groups.len() {
                if overlap(&groups[a].0, &groups[b].0) {
                    let (bb, members) = groups.swap_remove(b);
                    let g = &mut groups[a];
                    g.0 = (
                        g.0 .0.min(bb.0),
                        g.0 .1.max(bb.1),
                        g.0 .2.min(bb.2),
                        g.0 .3.max(bb.3),
                    );
                    g.1.extend(members);
                    merged = true;
                    break 'outer;
                }
            }
        }
        if !merged {
            break;
        }
    }
    let mut out = Vec::with_capacity(groups.len());
    for ((lo_x, hi_x, lo_y, hi_y), members) in groups {
        let i0 = ((lo_x - REACH_M) / RES_M).floor() as i64;
        let j0 = ((lo_y - REACH_M) / RES_M).floor() as i64;
        let width = ((hi_x + REACH_M) / RES_M).ceil() as i64 - i0;
        let height = ((hi_y + REACH_M) / RES_M).ceil() as i64 - j0;
        if (width * height) as u64 > MAX_REGION_AREA_PX {
            return Err(CliError::Config(format!(
                "the trajectories span a region of {width} x {height} pixels, more than {MAX_REGION_AREA_PX}; replay fewer or closer trajectories"
            )));
        }
        let (width, height) = (width as u32, height as u32);
        let poses: Vec<Pose2> = members
            .iter()
            .flat_map(|&m| trajectories[m].iter().copied())
            .collect();
        // A group larger than one region request is measured in bands of rows that each fit.
        let band_rows = (MAX_REGION_PIXELS / u64::from(width.max(1))).clamp(1, u64::from(height));
        let mut row = 0u32;
        while row < height {
            let rows = (band_rows as u32).min(height - row);
            let j = j0 + i64::from(row);
            out.push(Region {
                i0,
                j0: j,
                width,
                height: rows,
                gt: rasterize_region(elements, i0, j, width, rows, DEFAULT_HALF_WIDTH_M)?,
                covered: covered(&poses, i0, j, width, rows),
            });
            row += rows;
        }
    }
    Ok(out)
}

/// The IoU of the server's map over the regions; with `keep`, the map values of each.
pub async fn measure(
    conn: &mut MapConnection,
    map: &str,
    regions: &[Region],
    s_th: u8,
    keep: bool,
) -> Result<(MapIou, Vec<Vec<u8>>)> {
    let values = read_regions(conn, map, regions).await?;
    let mut counts = IouCounts::default();
    for (r, v) in regions.iter().zip(&values) {
        counts.add(v, s_th, &r.gt, &r.covered);
    }
    Ok((counts.finish(), if keep { values } else { Vec::new() }))
}

/// The map's raw values over every region, `[3, H, W]` each.
pub async fn read_regions(
    conn: &mut MapConnection,
    map: &str,
    regions: &[Region],
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::with_capacity(regions.len());
    for r in regions {
        out.push(crate::commands::region(conn, map, r.i0, r.j0, r.width, r.height).await?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::ElementClass;

    #[test]
    fn overlapping_trajectories_share_a_region_and_distant_ones_do_not() {
        let line = |x: f64, y: f64| -> Vec<Pose2> {
            (0..5)
                .map(|k| Pose2::new(x + 5.0 * k as f64, y, 0.0).unwrap())
                .collect()
        };
        let elements = vec![MapFrameElement {
            class: ElementClass::Divider,
            points_map_m: vec![[0.0, 0.0], [20.0, 0.0]],
        }];
        let r = regions(
            &[line(0.0, 0.0), line(10.0, 30.0), line(5000.0, 0.0)],
            &elements,
        )
        .unwrap();
        assert_eq!(r.len(), 2);
        let near = r.iter().find(|r| r.i0 < 100).unwrap();
        // Both near trajectories lie inside it: x from -35 to 65 m, y from -35 to 65 m.
        assert!(near.width as f64 * RES_M >= 100.0 && near.height as f64 * RES_M >= 100.0);
        assert!(near.gt.contains(&1) && near.covered_count() > 0);
        let far = r.iter().find(|r| r.i0 > 100).unwrap();
        assert!(!far.gt.contains(&1));
    }

    #[test]
    fn a_group_larger_than_one_request_is_cut_into_bands_that_tile_it() {
        // One trajectory 1.6 km east and 1.6 km north: about 5,570 x 5,570 pixels, more than
        // one request (4096 x 4096) holds.
        let poses: Vec<Pose2> = (0..=160)
            .map(|k| Pose2::new(10.0 * k as f64, 10.0 * k as f64, 0.78).unwrap())
            .collect();
        let elements = vec![MapFrameElement {
            class: ElementClass::Boundary,
            points_map_m: vec![[0.0, 0.0], [1600.0, 1600.0]],
        }];
        let r = regions(&[poses], &elements).unwrap();
        assert!(r.len() >= 2, "{} regions", r.len());
        let (i0, width) = (r[0].i0, r[0].width);
        let mut next_row = r[0].j0;
        for band in &r {
            assert_eq!((band.i0, band.width), (i0, width));
            assert_eq!(band.j0, next_row, "bands follow each other");
            assert!(u64::from(band.width) * u64::from(band.height) <= MAX_REGION_PIXELS);
            assert_eq!(
                band.gt.len(),
                3 * band.width as usize * band.height as usize
            );
            assert!(band.gt.contains(&1) && band.covered_count() > 0);
            next_row += i64::from(band.height);
        }
        assert!((next_row - r[0].j0) as f64 * RES_M >= 1600.0 + 70.0);
    }
}
