//! The vector map as GeoJSON (RFC 7946): one feature per element, a `LineString` per divider
//! or boundary (a ring's last position repeats its first) and a `Polygon` per ped crossing
//! (its ring closed, counter-clockwise), with the properties `class`, `confidence`, `map` and
//! `map_version`.
//!
//! With an anchor, positions are WGS84 `[longitude, latitude]` as RFC 7946 requires. Without
//! one they are the map frame's `[x, y]` metres, which RFC 7946 does not provide for: the
//! collection then carries the 2008 GeoJSON `crs` member naming a local engineering CRS
//! ([`LOCAL_CRS_WKT`], which GDAL reads), and its foreign member `hrmap` says `crs:
//! "map-frame-m"`. `hrmap` also names the map, its version, the anchor and the exported box in
//! the map frame.

use hrmap_core::{ElementClass, VectorElement};
use serde_json::{json, Value};

use crate::{Projector, Result};

/// The map frame as a WKT local CRS (metres; x and y as the map frame's axes).
pub const LOCAL_CRS_WKT: &str = "LOCAL_CS[\"HRMap map frame\",LOCAL_DATUM[\"HRMap map frame\",0],\
UNIT[\"metre\",1],AXIS[\"x\",EAST],AXIS[\"y\",NORTH]]";

/// What an export names besides its elements.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorsMeta {
    /// The map's name.
    pub map: String,
    /// The map's version (uploads merged when it was read).
    pub map_version: u64,
    /// The exported box in the map frame, `[min_x, min_y, max_x, max_y]` metres.
    pub bbox_map_m: [f64; 4],
}

/// A `FeatureCollection` of `elements` (map metres), in WGS84 through `projector` when there
/// is one.
pub fn vectors_geojson(
    elements: &[VectorElement],
    meta: &VectorsMeta,
    projector: Option<&Projector>,
) -> Result<Value> {
    let position = |p: &[f64; 2]| -> Result<Value> {
        Ok(match projector {
            Some(pr) => {
                let [lon, lat] = pr.map_to_lon_lat(*p)?;
                json!([lon, lat])
            }
            None => json!([p[0], p[1]]),
        })
    };
    let mut features = Vec::with_capacity(elements.len());
    for (id, e) in elements.iter().enumerate() {
        let mut ring: Vec<Value> = e.points_map_m.iter().map(position).collect::<Result<_>>()?;
        let geometry = if e.class == ElementClass::PedCrossing {
            if let Some(first) = ring.first().cloned() {
                ring.push(first);
            }
            json!({"type": "Polygon", "coordinates": [ring]})
        } else {
            json!({"type": "LineString", "coordinates": ring})
        };
        features.push(json!({
            "type": "Feature",
            "id": id,
            "geometry": geometry,
            "properties": {
                "class": e.class.name(),
                "confidence": e.confidence,
                "map": meta.map,
                "map_version": meta.map_version,
            },
        }));
    }
    let anchor = projector.map(|p| p.anchor().to_string());
    let mut collection = json!({
        "type": "FeatureCollection",
        "hrmap": {
            "map": meta.map,
            "map_version": meta.map_version,
            "crs": if projector.is_some() { "EPSG:4326" } else { "map-frame-m" },
            "anchor": anchor,
            "bbox_map_m": meta.bbox_map_m,
        },
        "features": features,
    });
    if projector.is_none() {
        collection["crs"] = json!({"type": "name", "properties": {"name": LOCAL_CRS_WKT}});
    }
    Ok(collection)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Anchor;

    fn elements() -> Vec<VectorElement> {
        vec![
            VectorElement {
                class: ElementClass::Divider,
                points_map_m: vec![[0.0, 0.0], [10.0, 0.0]],
                confidence: 0.75,
            },
            VectorElement {
                class: ElementClass::PedCrossing,
                points_map_m: vec![[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]],
                confidence: 1.0,
            },
        ]
    }

    fn meta() -> VectorsMeta {
        VectorsMeta {
            map: "m".into(),
            map_version: 7,
            bbox_map_m: [0.0, 0.0, 10.0, 3.0],
        }
    }

    #[test]
    fn without_an_anchor_positions_are_map_metres_and_the_crs_says_so() {
        let v = vectors_geojson(&elements(), &meta(), None).unwrap();
        assert_eq!(v["hrmap"]["crs"], "map-frame-m");
        assert_eq!(v["hrmap"]["anchor"], Value::Null);
        assert_eq!(v["crs"]["properties"]["name"], LOCAL_CRS_WKT);
        let f = v["features"].as_array().unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!(f[0]["geometry"]["type"], "LineString");
        assert_eq!(
            f[0]["geometry"]["coordinates"],
            json!([[0.0, 0.0], [10.0, 0.0]])
        );
        assert_eq!(f[0]["properties"]["class"], "divider");
        assert_eq!(f[0]["properties"]["map_version"], 7);
        let ring = &f[1]["geometry"]["coordinates"][0];
        assert_eq!(ring.as_array().unwrap().len(), 4, "closed: {ring}");
        assert_eq!(ring[0], ring[3]);
    }

    #[test]
    fn with_an_anchor_positions_are_longitude_then_latitude() {
        let a: Anchor = "preset:av2/PIT".parse().unwrap();
        let p = Projector::new(&a).unwrap();
        let v = vectors_geojson(&elements(), &meta(), Some(&p)).unwrap();
        assert_eq!(v["hrmap"]["crs"], "EPSG:4326");
        assert!(v.get("crs").is_none(), "RFC 7946: no crs member");
        let first = &v["features"][0]["geometry"]["coordinates"][0];
        let (lon, lat) = (first[0].as_f64().unwrap(), first[1].as_f64().unwrap());
        assert!((lon + 80.01294377242584).abs() < 1e-7 && (lat - 40.44177902989321).abs() < 1e-7);
    }
}
