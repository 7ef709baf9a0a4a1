//! `hrmap region`: raw values of a rectangle of global pixels, `[3, H, W]`, fetched in strips
//! that fit one request.

use hrmap_core::{CoreError, CHANNELS, MAX_REGION_PIXELS};

use crate::error::Result;
use hrmap_client::MapConnection;

/// Values of pixels `i0..i0+width`, `j0..j0+height`: element `[k, j - j0, i - i0]`.
pub async fn region(
    conn: &mut MapConnection,
    map: &str,
    i0: i64,
    j0: i64,
    width: u32,
    height: u32,
) -> Result<Vec<u8>> {
    if width == 0 || height == 0 {
        return Err(CoreError::InvalidRegion(format!("size {width}x{height} is empty")).into());
    }
    let (w, h) = (width as usize, height as usize);
    let rows_per_strip = (MAX_REGION_PIXELS / u64::from(width)).clamp(1, u64::from(height)) as u32;
    if u64::from(width) > MAX_REGION_PIXELS {
        return Err(CoreError::InvalidRegion(format!(
            "width {width} exceeds {MAX_REGION_PIXELS} pixels"
        ))
        .into());
    }
    let mut out = vec![0u8; CHANNELS * w * h];
    let mut row = 0u32;
    while row < height {
        let n = rows_per_strip.min(height - row);
        let strip = conn
            .get_region(map, i0, j0 + i64::from(row), width, n)
            .await?;
        let strip_plane = w * n as usize;
        for k in 0..CHANNELS {
            let dst = k * w * h + row as usize * w;
            out[dst..dst + strip_plane]
                .copy_from_slice(&strip[k * strip_plane..(k + 1) * strip_plane]);
        }
        row += n;
    }
    Ok(out)
}
