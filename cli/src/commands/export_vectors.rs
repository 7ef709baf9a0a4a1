//! `hrmap map export-vectors` and `export-raster`: a map's region (a box in the map frame, or
//! every tile the map has), vectorized in one piece ([`hrmap_core::vectorize_region`] at the
//! map's threshold, so elements run on across tile borders) and written as GeoJSON
//! ([`hrmap_gis::vectors_geojson`]), in WGS84 when an anchor is given; or as a Cloud Optimized
//! GeoTIFF of its values ([`hrmap_gis::region_cog`]) in the anchor's CRS.

use hrmap_core::{vectorize_region, VectorElement, VectorizeParams, RES_M, TILE_PX};
pub use hrmap_gis::BboxM;
use hrmap_gis::{vectors_geojson, Anchor, Projector, VectorsMeta};

use crate::error::{CliError, Result};
use hrmap_client::MapConnection;

/// The largest region exported in one piece, pixels: 100 M pixels (9 km² at 0.3 m; a whole
/// nuScenes location such as Boston Seaport), 300 MB of map values.
pub const MAX_EXPORT_PIXELS: u64 = 100_000_000;

/// A region of global pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// First column.
    pub i0: i64,
    /// First row.
    pub j0: i64,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl PixelBox {
    /// The pixels a box reaches, refused past [`MAX_EXPORT_PIXELS`].
    pub fn of_bbox(b: &BboxM) -> Result<Self> {
        let (i0, j0, w, h) = b.pixels();
        Self::bounded(i0, j0, w, h)
    }

    fn bounded(i0: i64, j0: i64, w: i64, h: i64) -> Result<Self> {
        let pixels = (w as u128) * (h as u128);
        if pixels > u128::from(MAX_EXPORT_PIXELS) {
            return Err(CliError::Config(format!(
                "the region is {w} x {h} pixels ({:.1} km²), more than the {MAX_EXPORT_PIXELS} \
                 pixels exported at once: export it in boxes (--bbox)",
                pixels as f64 * RES_M * RES_M / 1e6
            )));
        }
        Ok(Self {
            i0,
            j0,
            width: w as u32,
            height: h as u32,
        })
    }

    /// The box in map metres, `[min_x, min_y, max_x, max_y]`.
    pub fn bbox_m(&self) -> [f64; 4] {
        [
            self.i0 as f64 * RES_M,
            self.j0 as f64 * RES_M,
            (self.i0 + i64::from(self.width)) as f64 * RES_M,
            (self.j0 + i64::from(self.height)) as f64 * RES_M,
        ]
    }
}

/// A vectorized region and its GeoJSON.
#[derive(Debug)]
pub struct VectorExport {
    /// The elements, map metres.
    pub elements: Vec<VectorElement>,
    /// The region vectorized.
    pub region: PixelBox,
    /// The FeatureCollection.
    pub geojson: serde_json::Value,
}

/// A map's region read for an export: where, its values, and the map.
pub struct ExportRegion {
    /// The pixels.
    pub region: PixelBox,
    /// Their values, `[3, height, width]` (`read_region`'s layout).
    pub values: Vec<u8>,
    /// The map when read.
    pub info: hrmap_client::connection::MapInfo,
}

/// The pixels of `map` in `bbox` (default: every tile it has). An empty map is an error, as is
/// a region over [`MAX_EXPORT_PIXELS`].
pub async fn export_region(
    conn: &mut MapConnection,
    map: &str,
    bbox: Option<&BboxM>,
) -> Result<ExportRegion> {
    let info = conn.get_map(map).await?;
    let region = match bbox {
        Some(b) => PixelBox::of_bbox(b)?,
        None => {
            let tiles = conn.list_tiles(map).await?;
            if tiles.is_empty() {
                return Err(CliError::Config(format!(
                    "map '{map}' has no tiles yet: nothing to export"
                )));
            }
            let tx = tiles.iter().map(|(k, _)| i64::from(k.tx));
            let ty = tiles.iter().map(|(k, _)| i64::from(k.ty));
            let (tx0, tx1) = (tx.clone().min().unwrap_or(0), tx.max().unwrap_or(0));
            let (ty0, ty1) = (ty.clone().min().unwrap_or(0), ty.max().unwrap_or(0));
            let t = TILE_PX;
            PixelBox::bounded(tx0 * t, ty0 * t, (tx1 - tx0 + 1) * t, (ty1 - ty0 + 1) * t)?
        }
    };
    let values =
        crate::commands::region(conn, map, region.i0, region.j0, region.width, region.height)
            .await?;
    Ok(ExportRegion {
        region,
        values,
        info,
    })
}

/// `anchor`, else the map's own (None when it has none).
async fn anchor_or_maps(
    conn: &mut MapConnection,
    map: &str,
    anchor: Option<&Anchor>,
) -> Result<Option<Anchor>> {
    match anchor {
        Some(a) => Ok(Some(*a)),
        None => match conn.get_map_anchor(map).await? {
            Some(spec) => Ok(Some(spec.parse()?)),
            None => Ok(None),
        },
    }
}

/// The region of `map` in `bbox` (default: every tile it has) vectorized, as GeoJSON through
/// `anchor`, else the map's own anchor, when there is one. An empty map is an error, as is a
/// region too large.
pub async fn export_vectors(
    conn: &mut MapConnection,
    map: &str,
    bbox: Option<&BboxM>,
    anchor: Option<&Anchor>,
) -> Result<VectorExport> {
    let anchor = anchor_or_maps(conn, map, anchor).await?;
    let projector = anchor.as_ref().map(Projector::new).transpose()?;
    let ExportRegion {
        region,
        values,
        info,
    } = export_region(conn, map, bbox).await?;
    let elements = vectorize_region(
        &values,
        region.i0,
        region.j0,
        region.width,
        region.height,
        &VectorizeParams::with_threshold(info.policy.params.s_th),
    )?;
    let meta = VectorsMeta {
        map: map.to_owned(),
        map_version: info.uploads,
        bbox_map_m: region.bbox_m(),
    };
    let geojson = vectors_geojson(&elements, &meta, projector.as_ref())?;
    Ok(VectorExport {
        elements,
        region,
        geojson,
    })
}

/// A region of `map` (in `bbox`, default every tile it has) as a Cloud Optimized GeoTIFF's
/// bytes ([`hrmap_gis::region_cog`]), georeferenced through `anchor`, else the map's own, when
/// there is one.
pub async fn export_raster(
    conn: &mut MapConnection,
    map: &str,
    bbox: Option<&BboxM>,
    anchor: Option<&Anchor>,
) -> Result<(PixelBox, Vec<u8>)> {
    let anchor = anchor_or_maps(conn, map, anchor).await?;
    if let Some(a) = &anchor {
        a.validate()?;
    }
    let anchor = anchor.as_ref();
    let r = export_region(conn, map, bbox).await?;
    let p = r.region;
    let tiff = hrmap_gis::region_cog(&r.values, p.i0, p.j0, p.width, p.height, anchor)?;
    Ok((p, tiff))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_too_large_is_refused() {
        let huge: BboxM = "0,0,10000,10000".parse().unwrap();
        let e = PixelBox::of_bbox(&huge).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
    }

    #[test]
    fn a_box_covers_the_pixels_it_reaches() {
        let b: BboxM = "-0.1,0.0,0.6,0.3".parse().unwrap();
        let p = PixelBox::of_bbox(&b).unwrap();
        assert_eq!((p.i0, p.j0, p.width, p.height), (-1, 0, 3, 1));
        assert_eq!(p.bbox_m()[0], -0.3);
    }
}
