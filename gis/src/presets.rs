//! The known origins of the datasets' cities, as anchors (`preset:NAME`).
//!
//! - nuScenes (`nuscenes/LOCATION`): the map origin of each location (latitude, longitude) as
//!   `REFERENCE_COORDINATES` in nuscenes-devkit `python-sdk/nuscenes/scripts/export_poses.py`,
//!   which places a map point `(x, y)` at distance `hypot(x, y)` and bearing `atan(x / y)` from
//!   it on a sphere of radius 6,378,137 m: the azimuthal equidistant projection on that sphere
//!   ([`crate::Earth::Sphere`]), x east and y north.
//! - Argoverse 2 (`av2/CITY`): av2-api `src/av2/geometry/utm.py` (`CITY_ORIGIN_LATLONG_DICT`,
//!   `UTM_ZONE_MAP`; all zones north): a city-frame point is its UTM coordinates minus the
//!   origin's (`convert_city_coords_to_utm`), so the anchor is the zone's WGS84 UTM CRS
//!   (EPSG 32600 + zone) at the origin's UTM easting and northing, computed here with the same
//!   projection.

use crate::{Anchor, AnchorCrs, Earth, GisError, Projector, Result};

/// How a preset's anchor is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Preset {
    /// A tangent plane on the nuScenes devkit's sphere at this origin (latitude, longitude).
    NuScenes(f64, f64),
    /// The UTM zone (north) and the city origin (latitude, longitude) of an AV2 city.
    Av2 {
        /// UTM zone, north.
        zone: u16,
        /// Origin latitude, degrees.
        lat_deg: f64,
        /// Origin longitude, degrees.
        lon_deg: f64,
    },
}

/// Every preset by name.
pub const PRESETS: [(&str, Preset); 10] = [
    (
        "nuscenes/boston-seaport",
        Preset::NuScenes(42.336849169438615, -71.05785369873047),
    ),
    (
        "nuscenes/singapore-onenorth",
        Preset::NuScenes(1.2882100868743724, 103.78475189208984),
    ),
    (
        "nuscenes/singapore-hollandvillage",
        Preset::NuScenes(1.2993652317780957, 103.78217697143555),
    ),
    (
        "nuscenes/singapore-queenstown",
        Preset::NuScenes(1.2782562240223188, 103.76741409301758),
    ),
    ("av2/ATX", av2(14, 30.27464237939507, -97.7404457407424)),
    ("av2/DTW", av2(17, 42.29993066912924, -83.17555750783717)),
    ("av2/MIA", av2(17, 25.77452579915163, -80.19656914449405)),
    ("av2/PAO", av2(10, 37.416065, -122.13571963362166)),
    ("av2/PIT", av2(17, 40.44177902989321, -80.01294377242584)),
    ("av2/WDC", av2(18, 38.889377, -77.0355047439081)),
];

const fn av2(zone: u16, lat_deg: f64, lon_deg: f64) -> Preset {
    Preset::Av2 {
        zone,
        lat_deg,
        lon_deg,
    }
}

/// The anchor of preset `name`.
pub(crate) fn preset(name: &str) -> Result<Anchor> {
    let Some((_, p)) = PRESETS.iter().find(|(n, _)| *n == name) else {
        return Err(GisError::UnknownPreset {
            name: name.to_owned(),
            known: PRESETS.map(|(n, _)| n).join(", "),
        });
    };
    match *p {
        Preset::NuScenes(lat_deg, lon_deg) => Ok(Anchor {
            crs: AnchorCrs::Tangent {
                lat_deg,
                lon_deg,
                earth: Earth::Sphere,
            },
            easting_m: 0.0,
            northing_m: 0.0,
            rotation_rad: 0.0,
        }),
        Preset::Av2 {
            zone,
            lat_deg,
            lon_deg,
        } => {
            let utm = Anchor {
                crs: AnchorCrs::Epsg(32600 + zone),
                easting_m: 0.0,
                northing_m: 0.0,
                rotation_rad: 0.0,
            };
            let [e, n] = Projector::new(&utm)?.lon_lat_to_crs([lon_deg, lat_deg])?;
            Ok(Anchor {
                easting_m: e,
                northing_m: n,
                ..utm
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_places_the_map_origin_at_its_city_origin() {
        for (name, p) in PRESETS {
            let a: Anchor = format!("preset:{name}").parse().unwrap();
            let [lon, lat] = Projector::new(&a)
                .unwrap()
                .map_to_lon_lat([0.0, 0.0])
                .unwrap();
            let (lat0, lon0) = match p {
                Preset::NuScenes(lat, lon) => (lat, lon),
                Preset::Av2 {
                    lat_deg, lon_deg, ..
                } => (lat_deg, lon_deg),
            };
            assert!(
                (lat - lat0).abs() < 1e-9 && (lon - lon0).abs() < 1e-9,
                "{name}: {lat} {lon}"
            );
        }
    }

    #[test]
    fn the_pittsburgh_origin_has_its_utm_coordinates() {
        // GDAL's PROJ puts the PIT origin at
        // 583,710.0 E, 4,477,260.0 N (gdaltransform -s_srs EPSG:4326 -t_srs EPSG:32617), the value av2-api's pyproj computes.
        let a: Anchor = "preset:av2/PIT".parse().unwrap();
        assert_eq!(a.epsg(), Some(32617));
        assert!((a.easting_m - 583_710.0).abs() < 1.0, "{a}");
        assert!((a.northing_m - 4_477_260.0).abs() < 1.0, "{a}");
    }
}
