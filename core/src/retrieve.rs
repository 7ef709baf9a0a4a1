//! Retrieval of the local prior (paper eq. 1): local pixel `(r, c)` reads global pixel
//! `floor((R(yaw) * (x_r, y_c) + t) / res)`, nearest cell, no interpolation.

use crate::{
    floor_div_res, floor_div_res_approx, footprint_tiles, local_col_centre_y_m,
    local_row_centre_x_m, LocalValues, Pose2, Tile, TileKey, LOCAL_COLS, LOCAL_ROWS, TILE_PLANE,
    TILE_PX,
};

/// Where tiles come from: the server's store, the client's cache, a test's map.
pub trait TileSource {
    /// The tile at `key`, or `None` when absent (it reads as the policy's initial value).
    fn tile(&self, key: TileKey) -> Option<&Tile>;
}

/// The tiles that cover the local window at `pose` (every tile retrieval may read).
pub fn covering_tiles(pose: &Pose2) -> Vec<TileKey> {
    footprint_tiles(pose)
}

/// The raw local values `[3, 200, 100]` at `pose`; absent tiles read as `initial`.
pub fn retrieve_local<S: TileSource + ?Sized>(
    source: &S,
    pose: &Pose2,
    initial: u8,
) -> LocalValues {
    let mut out = LocalValues::filled(initial);
    retrieve_local_into(source, pose, initial, &mut out);
    out
}

/// [`retrieve_local`] into a caller's buffer (no allocation but the small tile grid).
pub fn retrieve_local_into<S: TileSource + ?Sized>(
    source: &S,
    pose: &Pose2,
    initial: u8,
    out: &mut LocalValues,
) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::retrieve_local_x86(source, pose, initial, out) {
        return;
    }
    retrieve_local_impl(source, pose, initial, out);
}

/// The retrieval loop; inlined into the dispatcher's per-CPU-feature copies.
#[inline(always)]
pub(crate) fn retrieve_local_impl<'a, S: TileSource + ?Sized>(
    source: &'a S,
    pose: &Pose2,
    initial: u8,
    out: &mut LocalValues,
) {
    let keys = covering_tiles(pose);
    let tx0 = keys.iter().map(|k| k.tx).min().unwrap_or(0);
    let ty0 = keys.iter().map(|k| k.ty).min().unwrap_or(0);
    let ntx = (keys.iter().map(|k| k.tx).max().unwrap_or(0) - tx0 + 1) as usize;
    let nty = (keys.iter().map(|k| k.ty).max().unwrap_or(0) - ty0 + 1) as usize;
    let mut grid: Vec<Option<&'a Tile>> = vec![None; ntx * nty];
    for key in &keys {
        grid[(key.tx - tx0) as usize + (key.ty - ty0) as usize * ntx] = source.tile(*key);
    }
    let (c, s) = pose.cos_sin();
    let (x_m, y_m) = (pose.x_m, pose.y_m);
    let mut s_yc = [0.0f64; LOCAL_COLS];
    let mut c_yc = [0.0f64; LOCAL_COLS];
    for col in 0..LOCAL_COLS {
        let yc = local_col_centre_y_m(col);
        s_yc[col] = s * yc;
        c_yc[col] = c * yc;
    }
    let plane = LOCAL_ROWS * LOCAL_COLS;
    let values = out.as_mut_slice();
    let (v0, rest) = values.split_at_mut(plane);
    let (v1, v2) = rest.split_at_mut(plane);
    type Planes<'a> = Option<(&'a [u8], &'a [u8], &'a [u8])>;
    let planes_of = |t: Option<&'a Tile>| -> Planes<'a> {
        t.map(|t| {
            let b = t.as_bytes();
            (
                &b[..TILE_PLANE],
                &b[TILE_PLANE..2 * TILE_PLANE],
                &b[2 * TILE_PLANE..3 * TILE_PLANE],
            )
        })
    };
    let (mut last_cell, mut last): (usize, Planes<'_>) = (usize::MAX, None);
    for r in 0..LOCAL_ROWS {
        let xr = local_row_centre_x_m(r);
        let (c_xr, s_xr) = (c * xr, s * xr);
        let o_row = r * LOCAL_COLS;
        let mut gi = [0i64; LOCAL_COLS];
        let mut gj = [0i64; LOCAL_COLS];
        let mut near = false;
        for col in 0..LOCAL_COLS {
            let (i, ni) = floor_div_res_approx((c_xr - s_yc[col]) + x_m);
            let (j, nj) = floor_div_res_approx((s_xr + c_yc[col]) + y_m);
            gi[col] = i;
            gj[col] = j;
            near |= ni | nj;
        }
        if near {
            for col in 0..LOCAL_COLS {
                gi[col] = floor_div_res((c_xr - s_yc[col]) + x_m);
                gj[col] = floor_div_res((s_xr + c_yc[col]) + y_m);
            }
        }
        for col in 0..LOCAL_COLS {
            let (i, j) = (gi[col], gj[col]);
            let cell_x = ((i >> 8) - i64::from(tx0)) as usize;
            let cell_y = ((j >> 8) - i64::from(ty0)) as usize;
            let cell = cell_x + cell_y * ntx;
            if cell != last_cell {
                last_cell = cell;
                last = if cell_x < ntx && cell_y < nty {
                    planes_of(grid[cell])
                } else {
                    None
                };
            }
            let o = o_row + col;
            match last {
                Some((p0, p1, p2)) => {
                    let off = (((j & (TILE_PX - 1)) << 8) | (i & (TILE_PX - 1))) as usize;
                    v0[o] = p0[off];
                    v1[o] = p1[off];
                    v2[o] = p2[off];
                }
                None => {
                    v0[o] = initial;
                    v1[o] = initial;
                    v2[o] = initial;
                }
            }
        }
    }
}
