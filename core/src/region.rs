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
