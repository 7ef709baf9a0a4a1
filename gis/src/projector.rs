//! Map points to an anchor's CRS and to WGS84 longitude and latitude.

use proj4rs::proj::Proj;
use proj4rs::transform::transform;

use crate::{Anchor, GisError, Result};

/// The transforms of one anchor.
pub struct Projector {
    anchor: Anchor,
    crs: Proj,
    wgs84: Proj,
    cos_sin: (f64, f64),
}

impl std::fmt::Debug for Projector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Projector")
            .field("anchor", &self.anchor)
            .finish_non_exhaustive()
    }
}

fn proj(definition: &str) -> Result<Proj> {
    Proj::from_proj_string(definition)
        .map_err(|e| GisError::Projection(format!("{definition}: {e}")))
}

impl Projector {
    /// The transforms of `anchor` (validated first).
    pub fn new(anchor: &Anchor) -> Result<Self> {
        anchor.validate()?;
        Ok(Self {
            anchor: *anchor,
            crs: proj(&anchor.proj_definition()?)?,
            wgs84: proj("+proj=longlat +datum=WGS84 +no_defs")?,
            cos_sin: (anchor.rotation_rad.cos(), anchor.rotation_rad.sin()),
        })
    }

    /// The anchor.
    pub fn anchor(&self) -> &Anchor {
        &self.anchor
    }

    /// A map point `[x, y]` (metres) in the anchor's CRS, `[easting, northing]` metres.
    pub fn map_to_crs(&self, p: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin;
        [
            self.anchor.easting_m + c * p[0] - s * p[1],
            self.anchor.northing_m + s * p[0] + c * p[1],
        ]
    }

    /// A map point `[x, y]` (metres) as WGS84 `[longitude, latitude]`, degrees.
    pub fn map_to_lon_lat(&self, p: [f64; 2]) -> Result<[f64; 2]> {
        let [e, n] = self.map_to_crs(p);
        let mut point = (e, n, 0.0);
        transform(&self.crs, &self.wgs84, &mut point)
            .map_err(|err| GisError::Projection(format!("({e}, {n}): {err}")))?;
        let out = [point.0.to_degrees(), point.1.to_degrees()];
        if out.iter().all(|v| v.is_finite()) {
            Ok(out)
        } else {
            Err(GisError::Projection(format!(
                "({e}, {n}) has no longitude and latitude"
            )))
        }
    }

    /// WGS84 `[longitude, latitude]` (degrees) in the anchor's CRS, `[easting, northing]`.
    pub fn lon_lat_to_crs(&self, lon_lat_deg: [f64; 2]) -> Result<[f64; 2]> {
        let mut point = (
            lon_lat_deg[0].to_radians(),
            lon_lat_deg[1].to_radians(),
            0.0,
        );
        transform(&self.wgs84, &self.crs, &mut point)
            .map_err(|err| GisError::Projection(format!("{lon_lat_deg:?}: {err}")))?;
        Ok([point.0, point.1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nuscenes_sphere_matches_the_devkit_formula() {
        // nuscenes-devkit's get_coordinate for (x, y) = (1500, 1200) m from the Boston origin:
        // bearing atan(x / y), distance hypot(x, y), on a sphere of radius 6,378,137 m.
        let (lat0, lon0) = (42.336849169438615_f64, -71.05785369873047_f64);
        let (x, y) = (1500.0_f64, 1200.0_f64);
        let (bearing, d) = (x.atan2(y), x.hypot(y) / 6_378_137.0);
        let (p1, l1) = (lat0.to_radians(), lon0.to_radians());
        let p2 = (p1.sin() * d.cos() + p1.cos() * d.sin() * bearing.cos()).asin();
        let l2 = l1 + (bearing.sin() * d.sin() * p1.cos()).atan2(d.cos() - p1.sin() * p2.sin());
        let a: Anchor = "preset:nuscenes/boston-seaport".parse().unwrap();
        let [lon, lat] = Projector::new(&a).unwrap().map_to_lon_lat([x, y]).unwrap();
        assert!(
            (lat - p2.to_degrees()).abs() < 1e-9,
            "{lat} {}",
            p2.to_degrees()
        );
        assert!(
            (lon - l2.to_degrees()).abs() < 1e-9,
            "{lon} {}",
            l2.to_degrees()
        );
    }

    #[test]
    fn rotation_and_offset_place_map_axes_in_the_crs() {
        let a: Anchor = "epsg:32617:583710:4477260:1.5707963267948966"
            .parse()
            .unwrap();
        let p = Projector::new(&a).unwrap();
        let [e, n] = p.map_to_crs([10.0, 0.0]);
        assert!((e - 583_710.0).abs() < 1e-9 && (n - 4_477_270.0).abs() < 1e-9);
        // And back through WGS84.
        let ll = p.map_to_lon_lat([10.0, 0.0]).unwrap();
        let [e2, n2] = p.lon_lat_to_crs(ll).unwrap();
        assert!((e2 - e).abs() < 1e-6 && (n2 - n).abs() < 1e-6, "{e2} {n2}");
    }
}
