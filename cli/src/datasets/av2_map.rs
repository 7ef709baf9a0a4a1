//! Argoverse 2 maps (`log_map_archive_*.json`): lane segments with their boundaries and
//! paint, pedestrian crossings (two edges), drivable areas; and the ground-truth vectors of a
//! window as MapTR/StreamMapNet build them, in the city frame:
//!
//! - dividers: painted lane boundaries (mark type other than `NONE`), one copy where two lanes
//!   share a boundary (the same points, in either direction);
//! - ped crossings: the polygon `edge1` followed by `edge2` reversed;
//! - boundaries: the outline of the union of the drivable areas (`outline::union_outline`).

use std::collections::HashSet;
use std::path::Path;

use hrmap_core::ElementClass;
use hrmap_render::{Paint, PaintBook};
use serde::Deserialize;

use super::outline::{union_outline, Area};
use crate::error::{CliError, Result};
pub use hrmap_core::MapFrameElement;

#[derive(Deserialize)]
struct Point3 {
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
struct LaneJson {
    left_lane_boundary: Vec<Point3>,
    right_lane_boundary: Vec<Point3>,
    left_lane_mark_type: String,
    right_lane_mark_type: String,
}

#[derive(Deserialize)]
struct CrossingJson {
    edge1: Vec<Point3>,
    edge2: Vec<Point3>,
}

#[derive(Deserialize)]
struct AreaJson {
    area_boundary: Vec<Point3>,
}

#[derive(Deserialize)]
struct MapJson {
    lane_segments: std::collections::BTreeMap<String, LaneJson>,
    pedestrian_crossings: std::collections::BTreeMap<String, CrossingJson>,
    drivable_areas: std::collections::BTreeMap<String, AreaJson>,
}

/// An Argoverse 2 map reduced to its GT elements (city frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Av2Map {
    /// Dividers, ped crossings and boundaries.
    pub elements: Vec<MapFrameElement>,
    /// Drivable area polygons (for tests, pictures and the camera renderer).
    pub drivable: Vec<Vec<[f64; 2]>>,
    /// The dividers' paint, from their mark types (`DASHED_WHITE`, ...).
    pub paint: PaintBook,
}

fn xy(points: &[Point3]) -> Vec<[f64; 2]> {
    points.iter().map(|p| [p.x, p.y]).collect()
}

fn boundary_key(points: &[[f64; 2]]) -> Vec<(i64, i64)> {
    let mut key: Vec<(i64, i64)> = points
        .iter()
        .map(|p| ((p[0] * 100.0).round() as i64, (p[1] * 100.0).round() as i64))
        .collect();
    if key.first() > key.last() {
        key.reverse();
    }
    key
}

impl Av2Map {
    /// Parses the JSON text of a map archive (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let map: MapJson = serde_json::from_str(text).map_err(|e| CliError::BadFile {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let mut elements = Vec::new();
        let mut seen = HashSet::new();
        let mut paint = PaintBook::default();
        for lane in map.lane_segments.values() {
            for (boundary, mark) in [
                (&lane.left_lane_boundary, &lane.left_lane_mark_type),
                (&lane.right_lane_boundary, &lane.right_lane_mark_type),
            ] {
                let pts = xy(boundary);
                if mark != "NONE" && pts.len() >= 2 && seen.insert(boundary_key(&pts)) {
                    if let Some(p) = Paint::from_av2(mark) {
                        paint.insert(&pts, p);
                    }
                    elements.push(MapFrameElement {
                        class: ElementClass::Divider,
                        points_map_m: pts,
                    });
                }
            }
        }
        for c in map.pedestrian_crossings.values() {
            let mut pts = xy(&c.edge1);
            pts.extend(xy(&c.edge2).into_iter().rev());
            if pts.len() >= 3 {
                elements.push(MapFrameElement {
                    class: ElementClass::PedCrossing,
                    points_map_m: pts,
                });
            }
        }
        let drivable: Vec<Vec<[f64; 2]>> = map
            .drivable_areas
            .values()
            .map(|a| xy(&a.area_boundary))
            .filter(|p| p.len() >= 3)
            .collect();
        let areas: Vec<Area> = drivable.iter().map(|p| Area::new(p.clone())).collect();
        let outline =
            super::guard::guarded(|| union_outline(&areas)).map_err(|e| CliError::BadFile {
                path: path.display().to_string(),
                reason: format!("drivable areas: {e}"),
            })?;
        for points in outline {
            elements.push(MapFrameElement {
                class: ElementClass::Boundary,
                points_map_m: points,
            });
        }
        Ok(Self {
            elements,
            drivable,
            paint,
        })
    }

    /// Reads the map archive JSON of a log folder (`DIR/map/log_map_archive_*.json`) or a file.
    pub fn read(path: &Path) -> Result<Self> {
        let file = if path.is_dir() {
            let dir = if path.join("map").is_dir() {
                path.join("map")
            } else {
                path.to_path_buf()
            };
            super::files::find_named(&dir, "log_map_archive_", ".json")?.ok_or_else(|| {
                CliError::BadFile {
                    path: dir.display().to_string(),
                    reason: "no log_map_archive_*.json here".into(),
                }
            })?
        } else {
            path.to_path_buf()
        };
        let text = crate::error::read_text(&file)?;
        Self::parse(&file, &text)
    }
}
