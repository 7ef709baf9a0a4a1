//! Argoverse 2 maps (`log_map_archive_*.json`): lane segments with their boundaries and
//! paint, pedestrian crossings (two edges), drivable areas; and the ground-truth vectors of a
//! window as MapTR/StreamMapNet build them, in the city frame:
//!
//! - dividers: painted lane boundaries (mark type other than `NONE`), one copy where two lanes
//!   share a boundary (the same points, in either direction);
//! - ped crossings: the polygon `edge1` followed by `edge2` reversed;
//! - boundaries: the outline of the union of the drivable areas. Each polygon edge is walked in
//!   0.1 m steps; a step lies on the outline iff exactly one side of it (5 cm off the edge) is
//!   inside some drivable area, so edges shared by two areas, or inside another area, drop out.
//!   Runs of outline steps become polylines.

use std::collections::HashSet;
use std::path::Path;

use hrmap_core::ElementClass;
use serde::Deserialize;

use crate::error::{ClientError, Result};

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

/// A GT element in the city frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CityElement {
    /// Class.
    pub class: ElementClass,
    /// Points, city metres.
    pub points: Vec<[f64; 2]>,
}

/// An Argoverse 2 map reduced to its GT elements (city frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Av2Map {
    /// Dividers, ped crossings and boundaries.
    pub elements: Vec<CityElement>,
    /// Drivable area polygons (for tests and pictures).
    pub drivable: Vec<Vec<[f64; 2]>>,
}

fn xy(points: &[Point3]) -> Vec<[f64; 2]> {
    points.iter().map(|p| [p.x, p.y]).collect()
}

/// Even-odd point-in-polygon.
fn inside(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut odd = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                odd = !odd;
            }
        }
    }
    odd
}

/// The outline of the union of `polys` as polylines (see the module docs).
pub fn union_outline(polys: &[Vec<[f64; 2]>], step_m: f64, side_m: f64) -> Vec<Vec<[f64; 2]>> {
    let in_union = |p: [f64; 2]| polys.iter().any(|poly| inside(p, poly));
    let mut out = Vec::new();
    for poly in polys {
        let n = poly.len();
        let mut run: Vec<[f64; 2]> = Vec::new();
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            if len == 0.0 {
                continue;
            }
            let (nx, ny) = (-dy / len * side_m, dx / len * side_m);
            let steps = (len / step_m).ceil().max(1.0) as usize;
            for s in 0..steps {
                let t = (s as f64 + 0.5) / steps as f64;
                let p = [a[0] + t * dx, a[1] + t * dy];
                let left = in_union([p[0] + nx, p[1] + ny]);
                let right = in_union([p[0] - nx, p[1] - ny]);
                if left != right {
                    if run.is_empty() {
                        run.push([
                            a[0] + (s as f64) / steps as f64 * dx,
                            a[1] + (s as f64) / steps as f64 * dy,
                        ]);
                    }
                    run.push([
                        a[0] + (s as f64 + 1.0) / steps as f64 * dx,
                        a[1] + (s as f64 + 1.0) / steps as f64 * dy,
                    ]);
                } else if run.len() >= 2 {
                    out.push(std::mem::take(&mut run));
                } else {
                    run.clear();
                }
            }
        }
        if run.len() >= 2 {
            out.push(run);
        }
    }
    out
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
        let map: MapJson = serde_json::from_str(text).map_err(|e| ClientError::BadFile {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let mut elements = Vec::new();
        let mut seen = HashSet::new();
        for lane in map.lane_segments.values() {
            for (boundary, mark) in [
                (&lane.left_lane_boundary, &lane.left_lane_mark_type),
                (&lane.right_lane_boundary, &lane.right_lane_mark_type),
            ] {
                let pts = xy(boundary);
                if mark != "NONE" && pts.len() >= 2 && seen.insert(boundary_key(&pts)) {
                    elements.push(CityElement {
                        class: ElementClass::Divider,
                        points: pts,
                    });
                }
            }
        }
        for c in map.pedestrian_crossings.values() {
            let mut pts = xy(&c.edge1);
            pts.extend(xy(&c.edge2).into_iter().rev());
            if pts.len() >= 3 {
                elements.push(CityElement {
                    class: ElementClass::PedCrossing,
                    points: pts,
                });
            }
        }
        let drivable: Vec<Vec<[f64; 2]>> = map
            .drivable_areas
            .values()
            .map(|a| xy(&a.area_boundary))
            .filter(|p| p.len() >= 3)
            .collect();
        for points in union_outline(&drivable, 0.1, 0.05) {
            elements.push(CityElement {
                class: ElementClass::Boundary,
                points,
            });
        }
        Ok(Self { elements, drivable })
    }

    /// Reads the map archive JSON of a log folder (`DIR/map/log_map_archive_*.json`) or a file.
    pub fn read(path: &Path) -> Result<Self> {
        let file = if path.is_dir() {
            let dir = if path.join("map").is_dir() {
                path.join("map")
            } else {
                path.to_path_buf()
            };
            std::fs::read_dir(&dir)
                .map_err(|source| ClientError::Io {
                    path: dir.display().to_string(),
                    source,
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .find(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("log_map_archive_") && n.ends_with(".json"))
                })
                .ok_or_else(|| ClientError::BadFile {
                    path: dir.display().to_string(),
                    reason: "no log_map_archive_*.json here".into(),
                })?
        } else {
            path.to_path_buf()
        };
        let text = crate::error::read_text(&file)?;
        Self::parse(&file, &text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_outline_of_two_touching_squares_skips_the_shared_edge() {
        let a = vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let b = vec![[10.0, 0.0], [20.0, 0.0], [20.0, 10.0], [10.0, 10.0]];
        let outline = union_outline(&[a, b], 0.1, 0.05);
        let total: f64 = outline
            .iter()
            .flat_map(|l| l.windows(2))
            .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
            .sum();
        // The union is a 20 x 10 rectangle: perimeter 60 (the shared edge x = 10 is interior).
        assert!((total - 60.0).abs() < 1e-6, "{total}");
    }

    #[test]
    fn a_square_inside_another_adds_no_outline() {
        let big = vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let small = vec![[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]];
        let outline = union_outline(&[big, small], 0.1, 0.05);
        let total: f64 = outline
            .iter()
            .flat_map(|l| l.windows(2))
            .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
            .sum();
        assert!((total - 40.0).abs() < 1e-6, "{total}");
    }
}
