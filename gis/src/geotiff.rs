//! A map region as a Cloud Optimized GeoTIFF: 8-bit map values, one band per class (divider,
//! ped_crossing, boundary; pixel-interleaved, the bands named in GDAL's metadata), 256 x 256
//! tiles compressed with Deflate, overviews halving until the image fits one tile (each pixel
//! the maximum of the four under it, as the viewer's levels), north up. As the COG layout
//! asks, every IFD comes before the image data, behind GDAL's "ghost" header
//! (`LAYOUT=IFDS_BEFORE_DATA`, `BLOCK_ORDER=ROW_MAJOR`, `BLOCK_LEADER=SIZE_AS_UINT4`,
//! `BLOCK_TRAILER=LAST_4_BYTES_REPEATED`: each tile follows its size and is followed by its last
//! 4 bytes), and the smallest overview's tiles come first, the full resolution's last. Classic
//! TIFF (32-bit offsets: at most 4 GB).
//!
//! Georeference: with an anchor, the anchor's CRS: an EPSG code as `ProjectedCSTypeGeoKey`, a
//! tangent plane as a user-defined azimuthal equidistant projection (`CT_AzimuthalEquidistant`
//! on WGS84, or on the sphere of radius 6,378,137 m); the pixel grid by `ModelPixelScale` and
//! `ModelTiepoint`, or by `ModelTransformation` when the anchor rotates the frame. Without
//! one, the map frame's metres, as a user-defined projected CRS named "HRMap map frame".

use hrmap_core::{CHANNELS, CHANNEL_NAMES, RES_M};

use crate::{Anchor, AnchorCrs, Earth, GisError, Result, SPHERE_RADIUS_M};

/// Tile side, pixels.
pub const COG_TILE: u32 = 256;

/// A region's values in `read_region`'s layout (`[3, height, width]`, row `y` at global row
/// `j0 + y`, rows growing northwards) as a COG file's bytes.
pub fn region_cog(
    values: &[u8],
    i0: i64,
    j0: i64,
    width: u32,
    height: u32,
    anchor: Option<&Anchor>,
) -> Result<Vec<u8>> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 || values.len() != CHANNELS * w * h {
        return Err(GisError::Projection(format!(
            "a {width} x {height} region needs {} values, got {}",
            CHANNELS * w * h,
            values.len()
        )));
    }
    // Full resolution, pixel-interleaved, north up.
    let mut image = vec![0u8; w * h * CHANNELS];
    for y in 0..h {
        let row = h - 1 - y;
        for x in 0..w {
            for k in 0..CHANNELS {
                image[(row * w + x) * CHANNELS + k] = values[k * w * h + y * w + x];
            }
        }
    }
    let mut levels = vec![(width, height, image)];
    while levels
        .last()
        .is_some_and(|(lw, lh, _)| *lw > COG_TILE || *lh > COG_TILE)
    {
        let (lw, lh, img) = levels.last().expect("a level");
        levels.push(halve(*lw, *lh, img));
    }
    let tiled: Vec<(u32, u32, Vec<Vec<u8>>)> = levels
        .iter()
        .map(|(lw, lh, img)| (*lw, *lh, tiles(*lw, *lh, img)))
        .collect();
    let geo = georeference(i0, j0, height, anchor)?;
    Ok(assemble(&tiled, &geo))
}

/// The next overview: half the size (rounded up), each pixel the maximum of the four under it.
fn halve(w: u32, h: u32, img: &[u8]) -> (u32, u32, Vec<u8>) {
    let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
    let (w, h) = (w as usize, h as usize);
    let mut out = vec![0u8; nw as usize * nh as usize * CHANNELS];
    for y in 0..h {
        for x in 0..w {
            for k in 0..CHANNELS {
                let o = &mut out[((y / 2) * nw as usize + x / 2) * CHANNELS + k];
                *o = (*o).max(img[(y * w + x) * CHANNELS + k]);
            }
        }
    }
    (nw, nh, out)
}

/// The level's tiles, row-major, each zlib-compressed (TIFF's Deflate), edges padded with 0.
fn tiles(w: u32, h: u32, img: &[u8]) -> Vec<Vec<u8>> {
    let t = COG_TILE as usize;
    let (w, h) = (w as usize, h as usize);
    let mut out = Vec::new();
    for ty in 0..h.div_ceil(t) {
        for tx in 0..w.div_ceil(t) {
            let mut tile = vec![0u8; t * t * CHANNELS];
            for y in 0..t.min(h - ty * t) {
                let src = ((ty * t + y) * w + tx * t) * CHANNELS;
                let n = t.min(w - tx * t) * CHANNELS;
                tile[y * t * CHANNELS..y * t * CHANNELS + n].copy_from_slice(&img[src..src + n]);
            }
            out.push(miniz_oxide::deflate::compress_to_vec_zlib(&tile, 6));
        }
    }
    out
}

/// A TIFF field's value.
#[derive(Clone)]
enum Value {
    Short(Vec<u16>),
    Long(Vec<u32>),
    Double(Vec<f64>),
    Ascii(String),
}

impl Value {
    fn kind_count(&self) -> (u16, u32) {
        match self {
            Value::Short(v) => (3, v.len() as u32),
            Value::Long(v) => (4, v.len() as u32),
            Value::Double(v) => (12, v.len() as u32),
            Value::Ascii(s) => (2, s.len() as u32 + 1),
        }
    }

    fn bytes(&self) -> Vec<u8> {
        match self {
            Value::Short(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Value::Long(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Value::Double(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Value::Ascii(s) => s.bytes().chain(std::iter::once(0)).collect(),
        }
    }
}

/// The first IFD's georeferencing fields.
struct Geo {
    fields: Vec<(u16, Value)>,
}

/// The GeoTIFF fields of a region whose first row is `j0`, `height` rows, first column `i0`.
fn georeference(i0: i64, j0: i64, height: u32, anchor: Option<&Anchor>) -> Result<Geo> {
    // The map-frame corner of the image's top-left pixel.
    let (x0, y1) = (i0 as f64 * RES_M, (j0 + i64::from(height)) as f64 * RES_M);
    let mut keys: Vec<[u16; 4]> = Vec::new();
    let mut doubles: Vec<f64> = Vec::new();
    let mut ascii = String::new();
    let mut double_key = |keys: &mut Vec<[u16; 4]>, id: u16, v: f64| {
        keys.push([id, 34736, 1, doubles.len() as u16]);
        doubles.push(v);
    };
    let mut citation = |keys: &mut Vec<[u16; 4]>, id: u16, text: &str| {
        let start = ascii.len() as u16;
        ascii.push_str(text);
        ascii.push('|');
        keys.push([id, 34737, text.len() as u16 + 1, start]);
    };
    keys.push([1024, 0, 1, 1]); // GTModelTypeGeoKey: projected
    keys.push([1025, 0, 1, 1]); // GTRasterTypeGeoKey: PixelIsArea
    let (corner, rotation) = match anchor {
        None => {
            citation(&mut keys, 1026, "HRMap map frame");
            keys.push([3072, 0, 1, 32767]); // ProjectedCSTypeGeoKey: user-defined
            keys.push([3076, 0, 1, 9001]); // ProjLinearUnitsGeoKey: metre
            ([x0, y1], 0.0)
        }
        Some(a) => {
            a.validate()?;
            let (c, s) = (a.rotation_rad.cos(), a.rotation_rad.sin());
            let corner = [
                a.easting_m + c * x0 - s * y1,
                a.northing_m + s * x0 + c * y1,
            ];
            match a.crs {
                AnchorCrs::Epsg(code) => keys.push([3072, 0, 1, code]),
                AnchorCrs::Tangent {
                    lat_deg,
                    lon_deg,
                    earth,
                } => {
                    citation(&mut keys, 1026, "HRMap anchor: azimuthal equidistant");
                    match earth {
                        Earth::Wgs84 => keys.push([2048, 0, 1, 4326]),
                        Earth::Sphere => {
                            keys.push([2048, 0, 1, 32767]); // GeographicTypeGeoKey
                            keys.push([2050, 0, 1, 32767]); // GeogGeodeticDatumGeoKey
                            keys.push([2054, 0, 1, 9102]); // GeogAngularUnitsGeoKey: degree
                            keys.push([2056, 0, 1, 32767]); // GeogEllipsoidGeoKey
                            double_key(&mut keys, 2057, SPHERE_RADIUS_M);
                            double_key(&mut keys, 2058, SPHERE_RADIUS_M);
                        }
                    }
                    keys.push([3072, 0, 1, 32767]); // ProjectedCSTypeGeoKey: user-defined
                    keys.push([3074, 0, 1, 32767]); // ProjectionGeoKey: user-defined
                    keys.push([3075, 0, 1, 12]); // ProjCoordTransGeoKey: AzimuthalEquidistant
                    keys.push([3076, 0, 1, 9001]); // ProjLinearUnitsGeoKey: metre
                    double_key(&mut keys, 3082, 0.0); // ProjFalseEastingGeoKey
                    double_key(&mut keys, 3083, 0.0); // ProjFalseNorthingGeoKey
                    double_key(&mut keys, 3088, lon_deg); // ProjCenterLongGeoKey
                    double_key(&mut keys, 3089, lat_deg); // ProjCenterLatGeoKey
                }
            }
            (corner, a.rotation_rad)
        }
    };
    keys.sort_by_key(|k| k[0]);
    let mut directory: Vec<u16> = vec![1, 1, 0, keys.len() as u16];
    directory.extend(keys.iter().flatten());
    let mut fields = Vec::new();
    if rotation == 0.0 {
        fields.push((33550, Value::Double(vec![RES_M, RES_M, 0.0])));
        fields.push((
            33922,
            Value::Double(vec![0.0, 0.0, 0.0, corner[0], corner[1], 0.0]),
        ));
    } else {
        let (c, s) = (rotation.cos(), rotation.sin());
        fields.push((
            34264,
            Value::Double(vec![
                RES_M * c,
                RES_M * s,
                0.0,
                corner[0],
                RES_M * s,
                -RES_M * c,
                0.0,
                corner[1],
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
            ]),
        ));
    }
    fields.push((34735, Value::Short(directory)));
    if !doubles.is_empty() {
        fields.push((34736, Value::Double(doubles)));
    }
    if !ascii.is_empty() {
        fields.push((34737, Value::Ascii(ascii)));
    }
    Ok(Geo { fields })
}

/// GDAL's ghost header: the structural metadata a COG reader checks first.
fn ghost() -> Vec<u8> {
    let body = "LAYOUT=IFDS_BEFORE_DATA\nBLOCK_ORDER=ROW_MAJOR\nBLOCK_LEADER=SIZE_AS_UINT4\n\
                BLOCK_TRAILER=LAST_4_BYTES_REPEATED\nKNOWN_INCOMPATIBLE_EDITION=NO\n ";
    format!(
        "GDAL_STRUCTURAL_METADATA_SIZE={:06} bytes\n{body}",
        body.len()
    )
    .into_bytes()
}

/// The file: header, ghost, every IFD (full resolution first, then the overviews), then the
/// tiles, the smallest overview's first.
fn assemble(levels: &[(u32, u32, Vec<Vec<u8>>)], geo: &Geo) -> Vec<u8> {
    let names: String = CHANNEL_NAMES
        .iter()
        .enumerate()
        .map(|(k, n)| {
            format!("<Item name=\"DESCRIPTION\" sample=\"{k}\" role=\"description\">{n}</Item>")
        })
        .collect();
    let gdal_metadata = format!("<GDALMetadata>{names}</GDALMetadata>");
    // Each level's fields, tile offsets left as zeros until the data's place is known.
    let ifd_fields = |n: usize, offsets: Vec<u32>| -> Vec<(u16, Value)> {
        let (w, h, tiles) = &levels[n];
        let mut f = vec![
            (254, Value::Long(vec![u32::from(n > 0)])),
            (256, Value::Long(vec![*w])),
            (257, Value::Long(vec![*h])),
            (258, Value::Short(vec![8; CHANNELS])),
            (259, Value::Short(vec![8])),
            (262, Value::Short(vec![1])),
            (277, Value::Short(vec![CHANNELS as u16])),
            (284, Value::Short(vec![1])),
            (322, Value::Long(vec![COG_TILE])),
            (323, Value::Long(vec![COG_TILE])),
            (324, Value::Long(offsets)),
            (
                325,
                Value::Long(tiles.iter().map(|t| t.len() as u32).collect()),
            ),
            (338, Value::Short(vec![0; CHANNELS - 1])),
            (339, Value::Short(vec![1; CHANNELS])),
        ];
        if n == 0 {
            f.extend(geo.fields.iter().cloned());
            f.push((42112, Value::Ascii(gdal_metadata.clone())));
        }
        f.sort_by_key(|(tag, _)| *tag);
        f
    };
    // An IFD's size: count, entries, next offset, then its values over 4 bytes (word-aligned).
    let ifd_len = |fields: &[(u16, Value)]| -> usize {
        let external: usize = fields
            .iter()
            .map(|(_, v)| v.bytes().len())
            .filter(|&n| n > 4)
            .map(|n| n + n % 2)
            .sum();
        2 + 12 * fields.len() + 4 + external
    };
    let ghost = ghost();
    let first_ifd = 8 + ghost.len() + ghost.len() % 2;
    let sizes: Vec<usize> = levels
        .iter()
        .enumerate()
        .map(|(n, (_, _, tiles))| ifd_len(&ifd_fields(n, vec![0; tiles.len()])))
        .collect();
    let data_start = first_ifd + sizes.iter().sum::<usize>();
    // Tile data: the smallest level first.
    let mut offsets: Vec<Vec<u32>> = vec![Vec::new(); levels.len()];
    let mut at = data_start;
    for n in (0..levels.len()).rev() {
        for t in &levels[n].2 {
            // Each tile behind its size (4 bytes) and before its last 4 bytes repeated.
            offsets[n].push((at + 4) as u32);
            at += 4 + t.len() + 4;
        }
    }
    let mut out = Vec::with_capacity(at);
    out.extend_from_slice(b"II");
    out.extend_from_slice(&42u16.to_le_bytes());
    out.extend_from_slice(&(first_ifd as u32).to_le_bytes());
    out.extend_from_slice(&ghost);
    out.resize(first_ifd, 0);
    let mut ifd_at = first_ifd;
    for n in 0..levels.len() {
        let fields = ifd_fields(n, offsets[n].clone());
        let next = if n + 1 < levels.len() {
            (ifd_at + sizes[n]) as u32
        } else {
            0
        };
        let mut external_at = ifd_at + 2 + 12 * fields.len() + 4;
        let mut external = Vec::new();
        out.extend_from_slice(&(fields.len() as u16).to_le_bytes());
        for (tag, value) in &fields {
            let (kind, count) = value.kind_count();
            let bytes = value.bytes();
            out.extend_from_slice(&tag.to_le_bytes());
            out.extend_from_slice(&kind.to_le_bytes());
            out.extend_from_slice(&count.to_le_bytes());
            if bytes.len() <= 4 {
                let mut inline = [0u8; 4];
                inline[..bytes.len()].copy_from_slice(&bytes);
                out.extend_from_slice(&inline);
            } else {
                out.extend_from_slice(&(external_at as u32).to_le_bytes());
                external_at += bytes.len() + bytes.len() % 2;
                external.extend_from_slice(&bytes);
                if bytes.len() % 2 == 1 {
                    external.push(0);
                }
            }
        }
        out.extend_from_slice(&next.to_le_bytes());
        out.extend_from_slice(&external);
        ifd_at += sizes[n];
        debug_assert_eq!(out.len(), ifd_at);
    }
    for n in (0..levels.len()).rev() {
        for t in &levels[n].2 {
            out.extend_from_slice(&(t.len() as u32).to_le_bytes());
            out.extend_from_slice(t);
            out.extend_from_slice(&t[t.len() - 4..]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_becomes_a_tiled_tiff_with_its_overviews_and_ifds_first() {
        let (w, h) = (600u32, 300u32);
        let mut values = vec![0u8; 3 * (w * h) as usize];
        values[(w * h) as usize + 5] = 200; // a crossing pixel, bottom row
        let tiff = region_cog(&values, -10, 20, w, h, None).unwrap();
        assert_eq!(&tiff[..4], b"II*\0");
        let first = u32::from_le_bytes(tiff[4..8].try_into().unwrap()) as usize;
        assert!(tiff[8..first].starts_with(b"GDAL_STRUCTURAL_METADATA_SIZE="));
        // Levels 600 x 300, 300 x 150, 150 x 75: three IFDs, all before the first tile.
        let mut ifds = Vec::new();
        let mut at = first;
        while at != 0 {
            ifds.push(at);
            let count = u16::from_le_bytes(tiff[at..at + 2].try_into().unwrap()) as usize;
            let next = at + 2 + 12 * count;
            at = u32::from_le_bytes(tiff[next..next + 4].try_into().unwrap()) as usize;
        }
        assert_eq!(ifds.len(), 3);
        // The smallest level's single tile comes first after the IFDs.
        let data_start = tiff.len() - {
            let mut total = 0;
            for t in [
                tiles(600, 300, &vec![0; 600 * 300 * 3]),
                tiles(300, 150, &vec![0; 300 * 150 * 3]),
            ] {
                total += t.iter().map(Vec::len).sum::<usize>();
            }
            total + tiles(150, 75, &vec![0; 150 * 75 * 3])[0].len() + 8 * (3 * 2 + 2 + 1)
        };
        assert!(ifds.iter().all(|&i| i < data_start));
        assert!(region_cog(&values[1..], 0, 0, w, h, None).is_err());
    }

    #[test]
    fn overviews_keep_the_maximum() {
        let img = vec![0, 0, 0, 9, 0, 0, 0, 0, 1, 0, 0, 0];
        let (w, h, out) = halve(2, 2, &img);
        assert_eq!((w, h), (1, 1));
        assert_eq!(out, vec![9, 0, 1]);
    }
}
