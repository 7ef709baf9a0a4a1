//! Ground truth in the global pixel grid: map-frame elements rasterized over a region of
//! global pixels with the client's rule (pixel `(k, i, j)` is 1 iff an element of class `k`
//! passes within the half width of the pixel centre `((i + 0.5) * 0.3, (j + 0.5) * 0.3)`;
//! crossings filled). The region is covered by yaw-0 windows placed so that their pixel centres
//! are the global pixel centres (a window at `(0.3 * mx, 0.3 * my)` has local pixel `(r, c)` on
//! global pixel `(mx + 99 - r, my + 49 - c)`), so the result is the local rasterizer's, exactly
//! the rule the vehicles upload with. Layout as [`crate::read_region`]: `[3, height, width]`,
//! element `[k, j - j0, i - i0]`.

use crate::{
    region_tiles, CoreError, LocalRaster, MapElement, MapFrameElement, Rasterizer, CHANNELS,
    LOCAL_COLS, LOCAL_ROWS, RES_M,
};

/// Rasterizes `elements` (points in map metres) over the region.
pub fn rasterize_region(
    elements: &[MapFrameElement],
    i0: i64,
    j0: i64,
    width: u32,
    height: u32,
    half_width_m: f64,
) -> Result<Vec<u8>, CoreError> {
    region_tiles(i0, j0, width, height)?;
    let mut rasterizer = Rasterizer::new(half_width_m)?;
    for (n, e) in elements.iter().enumerate() {
        e.validate_in_map()
            .map_err(|reason| CoreError::InvalidElement {
                index: Some(n),
                reason,
            })?;
    }
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![0u8; CHANNELS * w * h];
    let mut local = LocalRaster::zeros();
    let margin = half_width_m + 1.0;
    let bboxes: Vec<_> = elements.iter().map(|e| bbox(&e.points_map_m)).collect();
    let mut ib = i0;
    while ib < i0 + width as i64 {
        let mut jb = j0;
        while jb < j0 + height as i64 {
            let (mx, my) = (ib + 100, jb + 50);
            let (px, py) = (mx as f64 * RES_M, my as f64 * RES_M);
            let ego: Vec<MapElement> = elements
                .iter()
                .zip(&bboxes)
                .filter(|(_, &(lo_x, hi_x, lo_y, hi_y))| {
                    hi_x >= px - 30.0 - margin
                        && lo_x <= px + 30.0 + margin
                        && hi_y >= py - 15.0 - margin
                        && lo_y <= py + 15.0 + margin
                })
                .map(|(e, _)| {
                    MapElement::new(
                        e.class,
                        e.points_map_m
                            .iter()
                            .map(|p| [p[0] - px, p[1] - py])
                            .collect(),
                    )
                })
                .collect();
            if !ego.is_empty() {
                rasterizer.rasterize_into(&ego, &mut local)?;
                for k in 0..CHANNELS {
                    for r in 0..LOCAL_ROWS {
                        let i = mx + 99 - r as i64;
                        if i < i0 || i >= i0 + width as i64 {
                            continue;
                        }
                        for c in 0..LOCAL_COLS {
                            let j = my + 49 - c as i64;
                            if j < j0 || j >= j0 + height as i64 {
                                continue;
                            }
                            if local.get(k, r, c) == 1 {
                                out[k * w * h + (j - j0) as usize * w + (i - i0) as usize] = 1;
                            }
                        }
                    }
                }
            }
            jb += LOCAL_COLS as i64;
        }
        ib += LOCAL_ROWS as i64;
    }
    Ok(out)
}

fn bbox(points: &[[f64; 2]]) -> (f64, f64, f64, f64) {
    points.iter().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), p| (a.min(p[0]), b.max(p[0]), c.min(p[1]), d.max(p[1])),
    )
}

impl MapFrameElement {
    /// Checks the element (finite, at least two points).
    fn validate_in_map(&self) -> Result<(), String> {
        if self.points_map_m.len() < 2 {
            return Err(format!("a {} needs at least 2 points", self.class));
        }
        if self.points_map_m.iter().flatten().any(|v| !v.is_finite()) {
            return Err("a coordinate is not finite".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ElementClass;

    #[test]
    fn a_line_in_map_metres_covers_the_pixels_within_the_half_width() {
        // A diagonal divider from (100, 200) to (180, 260) m over a region spanning several
        // windows, negative offsets included.
        let e = MapFrameElement::new(ElementClass::Divider, vec![[100.0, 200.0], [180.0, 260.0]]);
        let (i0, j0, w, h) = (300, 640, 330, 240);
        let out = rasterize_region(&[e], i0, j0, w, h, 0.45).unwrap();
        let mut count = 0;
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                let c = [((i0 + i) as f64 + 0.5) * 0.3, ((j0 + j) as f64 + 0.5) * 0.3];
                let d = crate::testing::point_segment_distance(c, [100.0, 200.0], [180.0, 260.0]);
                let got = out[(j * w as i64 + i) as usize];
                if (d - 0.45).abs() > 1e-6 {
                    assert_eq!(got == 1, d <= 0.45, "pixel ({}, {}) at {d}", i0 + i, j0 + j);
                }
                count += got as usize;
            }
        }
        assert!(count > 500, "{count}");
        assert!(out[w as usize * h as usize..].iter().all(|&v| v == 0));
    }

    #[test]
    fn bad_regions_and_elements_are_refused() {
        let e = MapFrameElement::new(ElementClass::Divider, vec![[0.0, 0.0]]);
        assert!(rasterize_region(&[e], 0, 0, 10, 10, 0.45).is_err());
        assert!(rasterize_region(&[], 0, 0, 0, 10, 0.45).is_err());
    }
}
