//! Rectangular regions of raw global values, `[3, H, W]`.

use crate::{CoreError, TileKey, TileSource, CHANNELS, TILE_PX};

/// Largest region served in one piece, in pixels (W x H).
pub const MAX_REGION_PIXELS: u64 = 4096 * 4096;

/// The tiles a region of global pixels `i0..i0+width`, `j0..j0+height` overlaps, after checking
/// it: not empty, at most [`MAX_REGION_PIXELS`], inside the tile index range.
pub fn region_tiles(i0: i64, j0: i64, width: u32, height: u32) -> Result<Vec<TileKey>, CoreError> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 {
        return Err(CoreError::InvalidRegion(format!(
            "size {width}x{height} is empty"
        )));
    }
    if pixels > MAX_REGION_PIXELS {
        return Err(CoreError::InvalidRegion(format!(
            "size {width}x{height} exceeds {MAX_REGION_PIXELS} pixels per request"
        )));
    }
    let limit = i64::from(i32::MAX) * TILE_PX;
    let (i1, j1) = (
        i0.saturating_add(i64::from(width)),
        j0.saturating_add(i64::from(height)),
    );
    if [i0, j0, i1, j1].iter().any(|v| v.saturating_abs() > limit) {
        return Err(CoreError::InvalidRegion(format!(
            "origin ({i0}, {j0}) is outside the tile index range"
        )));
    }
    let mut keys = Vec::new();
    for ty in (j0 >> 8)..=((j1 - 1) >> 8) {
        for tx in (i0 >> 8)..=((i1 - 1) >> 8) {
            keys.push(TileKey::new(tx as i32, ty as i32));
        }
    }
    Ok(keys)
}

/// The region of whole tiles `(i0, j0, width, height)` that the square of half side
/// `radius_m` centred on map point `(x_m, y_m)` reaches: what a vehicle there asks for when it
/// wants the map around it (`GetVectors` around a pose). The coordinates must be finite and the
/// radius positive; the region is checked as [`region_tiles`] checks it, and a radius of at most
/// 230.4 m (three tiles) always gives at most 8 x 8 tiles.
pub fn tiles_around(x_m: f64, y_m: f64, radius_m: f64) -> Result<(i64, i64, u32, u32), CoreError> {
    if !(x_m.is_finite() && y_m.is_finite() && radius_m.is_finite() && radius_m > 0.0) {
        return Err(CoreError::InvalidRegion(format!(
            "around ({x_m}, {y_m}) within {radius_m} m: the position must be finite and the \
             radius positive"
        )));
    }
    let limit = (i64::from(i32::MAX) * TILE_PX) as f64 * crate::RES_M;
    if [
        x_m - radius_m,
        y_m - radius_m,
        x_m + radius_m,
        y_m + radius_m,
    ]
    .iter()
    .any(|v| v.abs() >= limit)
    {
        return Err(CoreError::InvalidRegion(format!(
            "around ({x_m}, {y_m}) within {radius_m} m reaches outside the tile index range"
        )));
    }
    let lo = crate::PixelIndex::of_point(x_m - radius_m, y_m - radius_m).tile();
    let hi = crate::PixelIndex::of_point(x_m + radius_m, y_m + radius_m).tile();
    let (cols, rows) = (
        i64::from(hi.tx) - i64::from(lo.tx) + 1,
        i64::from(hi.ty) - i64::from(lo.ty) + 1,
    );
    let side = |tiles: i64| u32::try_from(tiles * TILE_PX).ok();
    let (Some(width), Some(height)) = (side(cols), side(rows)) else {
        return Err(CoreError::InvalidRegion(format!(
            "around ({x_m}, {y_m}) within {radius_m} m is {cols} x {rows} tiles"
        )));
    };
    region_tiles(lo.i0(), lo.j0(), width, height)?;
    Ok((lo.i0(), lo.j0(), width, height))
}

/// Values of global pixels `i0..i0+width`, `j0..j0+height`: element `[k, j - j0, i - i0]` is
/// channel `k` of pixel `(i, j)`; absent tiles read as `initial`.
pub fn read_region<S: TileSource + ?Sized>(
    source: &S,
    i0: i64,
    j0: i64,
    width: u32,
    height: u32,
    initial: u8,
) -> Result<Vec<u8>, CoreError> {
    let keys = region_tiles(i0, j0, width, height)?;
    let (i1, j1) = (i0 + i64::from(width), j0 + i64::from(height));
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![initial; CHANNELS * w * h];
    for key in keys {
        let Some(tile) = source.tile(key) else {
            continue;
        };
        let (ti0, tj0) = (key.i0(), key.j0());
        let (ia, ib) = (i0.max(ti0), i1.min(ti0 + TILE_PX));
        let (ja, jb) = (j0.max(tj0), j1.min(tj0 + TILE_PX));
        let len = (ib - ia) as usize;
        for k in 0..CHANNELS {
            for j in ja..jb {
                let src = crate::Tile::index(k, (ia - ti0) as usize, (j - tj0) as usize);
                let dst = k * w * h + (j - j0) as usize * w + (ia - i0) as usize;
                out[dst..dst + len].copy_from_slice(&tile.as_bytes()[src..src + len]);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod around_tests {
    use super::*;

    #[test]
    fn the_tiles_around_a_pose_are_whole_and_cover_the_square() {
        // 76.8 m tiles: a point in tile (0, 0) with 10 m around it stays in it.
        assert_eq!(tiles_around(38.4, 38.4, 10.0).unwrap(), (0, 0, 256, 256));
        // Reaching across the origin takes the four tiles around it.
        assert_eq!(tiles_around(0.0, 0.0, 1.0).unwrap(), (-256, -256, 512, 512));
        // Any pose with 230.4 m around it fits in 8 x 8 tiles (the GetVectors bound).
        for x in [0.0, 0.1, 38.4, 76.79, -1000.05] {
            let (_, _, w, h) = tiles_around(x, -x, 230.4).unwrap();
            assert!(w <= 2048 && h <= 2048, "{x}: {w} x {h}");
        }
        for (x, y, r) in [
            (f64::NAN, 0.0, 1.0),
            (0.0, f64::INFINITY, 1.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, -1.0),
            (0.0, 0.0, f64::NAN),
            (1e300, 0.0, 1.0),
            (0.0, 0.0, 1e7),
        ] {
            assert!(tiles_around(x, y, r).is_err(), "({x}, {y}, {r})");
        }
    }
}
