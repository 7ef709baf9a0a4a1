//! A nuScenes location's map expansion (`maps/expansion/<location>.json`, version >= 1.3)
//! reduced to GT elements in the map frame as MapTR builds them:
//!
//! - dividers: `road_divider` and `lane_divider` lines;
//! - ped crossings: `ped_crossing` polygons (exterior);
//! - boundaries: the outline (exterior and holes) of the union of `road_segment` and `lane`
//!   polygons (`outline::union_outline`).

use hrmap_render::paint::{LinePair, Paint, PaintColor, Pattern};
use hrmap_render::PaintBook;
use std::collections::HashMap;
use std::path::Path;

use hrmap_core::{ElementClass, MapFrameElement};
use serde::Deserialize;

use super::outline::{union_outline, Area};
use crate::error::{read_text, CliError, Result};

#[derive(Deserialize)]
struct NodeRow {
    token: String,
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
struct LineRow {
    token: String,
    node_tokens: Vec<String>,
}

#[derive(Deserialize)]
struct HoleRow {
    node_tokens: Vec<String>,
}

#[derive(Deserialize)]
struct PolygonRow {
    token: String,
    exterior_node_tokens: Vec<String>,
    #[serde(default)]
    holes: Vec<HoleRow>,
}

#[derive(Deserialize)]
struct LineRecord {
    line_token: String,
}

#[derive(Deserialize)]
struct PolygonRecord {
    polygon_token: String,
}

#[derive(Deserialize)]
struct ExpansionJson {
    version: String,
    node: Vec<NodeRow>,
    line: Vec<LineRow>,
    polygon: Vec<PolygonRow>,
    #[serde(default)]
    road_segment: Vec<PolygonRecord>,
    #[serde(default)]
    lane: Vec<PolygonRecord>,
    #[serde(default)]
    ped_crossing: Vec<PolygonRecord>,
    #[serde(default)]
    road_divider: Vec<LineRecord>,
    #[serde(default)]
    lane_divider: Vec<LineRecord>,
}

/// The lowest map expansion version read (`major.minor`).
pub const MIN_EXPANSION_VERSION: (u32, u32) = (1, 3);

fn parse_version(v: &str) -> Option<(u32, u32)> {
    let mut parts = v.split('.');
    let major = parts.next()?.trim().parse().ok()?;
    let minor = parts.next().map_or(Some(0), |m| m.trim().parse().ok())?;
    Some((major, minor))
}

/// A location's map expansion reduced to GT elements (map frame).
#[derive(Debug, Clone, PartialEq)]
pub struct NuScenesMap {
    /// Location.
    pub location: String,
    /// Dividers, ped crossings and boundaries.
    pub elements: Vec<MapFrameElement>,
    /// The road polygons' exteriors (road segments and lanes): the renderer's drivable area.
    pub drivable: Vec<Vec<[f64; 2]>>,
    /// The dividers' paint: road dividers (between the directions) a double solid yellow in
    /// Boston and a solid white in Singapore (left-hand traffic, white centre lines), lane
    /// dividers dashed white (the expansion's segment types are not read).
    pub paint: PaintBook,
}

impl NuScenesMap {
    /// Reads `dataroot/maps/expansion/<location>.json`.
    pub fn read(dataroot: &Path, location: &str) -> Result<Self> {
        let path = dataroot
            .join("maps")
            .join("expansion")
            .join(format!("{location}.json"));
        let text = read_text(&path)?;
        Self::parse(&path, location, &text)
    }

    /// Parses a map expansion's JSON (`path` names it in errors).
    pub fn parse(path: &Path, location: &str, text: &str) -> Result<Self> {
        let bad = |reason: String| CliError::BadFile {
            path: path.display().to_string(),
            reason,
        };
        let map: ExpansionJson = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        match parse_version(&map.version) {
            Some(v) if v >= MIN_EXPANSION_VERSION => {}
            _ => {
                return Err(bad(format!(
                    "map expansion version {}; {}.{} or later is needed",
                    map.version, MIN_EXPANSION_VERSION.0, MIN_EXPANSION_VERSION.1
                )))
            }
        }
        let nodes: HashMap<&str, [f64; 2]> = map
            .node
            .iter()
            .map(|n| (n.token.as_str(), [n.x, n.y]))
            .collect();
        let points = |tokens: &[String], what: &str| -> Result<Vec<[f64; 2]>> {
            tokens
                .iter()
                .map(|t| {
                    nodes
                        .get(t.as_str())
                        .copied()
                        .ok_or_else(|| bad(format!("{what}: node {t} is not in the node table")))
                })
                .collect()
        };
        let lines: HashMap<&str, &LineRow> =
            map.line.iter().map(|l| (l.token.as_str(), l)).collect();
        let polygons: HashMap<&str, &PolygonRow> =
            map.polygon.iter().map(|p| (p.token.as_str(), p)).collect();
        let line = |token: &str| -> Result<Vec<[f64; 2]>> {
            let l = lines
                .get(token)
                .ok_or_else(|| bad(format!("line {token} is not in the line table")))?;
            points(&l.node_tokens, &format!("line {token}"))
        };
        let polygon = |token: &str| -> Result<Area> {
            let p = polygons
                .get(token)
                .ok_or_else(|| bad(format!("polygon {token} is not in the polygon table")))?;
            let what = format!("polygon {token}");
            Ok(Area::with_holes(
                points(&p.exterior_node_tokens, &what)?,
                p.holes
                    .iter()
                    .map(|h| points(&h.node_tokens, &what))
                    .collect::<Result<_>>()?,
            ))
        };

        let mut elements = Vec::new();
        let mut paint = PaintBook::default();
        let centre = if location.starts_with("singapore") {
            Paint::single(PaintColor::White, Pattern::Solid)
        } else {
            Paint {
                color: PaintColor::Yellow,
                lines: LinePair::Double(Pattern::Solid, Pattern::Solid),
            }
        };
        let lane_line = Paint::single(PaintColor::White, Pattern::Dashed);
        let n_road = map.road_divider.len();
        for (k, r) in map.road_divider.iter().chain(&map.lane_divider).enumerate() {
            let pts = line(&r.line_token)?;
            if pts.len() >= 2 {
                paint.insert(&pts, if k < n_road { centre } else { lane_line });
                elements.push(MapFrameElement {
                    class: ElementClass::Divider,
                    points_map_m: pts,
                });
            }
        }
        for r in &map.ped_crossing {
            let area = polygon(&r.polygon_token)?;
            if area.exterior.len() >= 3 {
                elements.push(MapFrameElement {
                    class: ElementClass::PedCrossing,
                    points_map_m: area.exterior,
                });
            }
        }
        let road: Vec<Area> = map
            .road_segment
            .iter()
            .chain(&map.lane)
            .map(|r| polygon(&r.polygon_token))
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .filter(|a| a.exterior.len() >= 3)
            .collect();
        let drivable = road.iter().map(|a| a.exterior.clone()).collect();
        let outline = super::guard::guarded(|| union_outline(&road))
            .map_err(|e| bad(format!("road polygons: {e}")))?;
        for points in outline {
            elements.push(MapFrameElement {
                class: ElementClass::Boundary,
                points_map_m: points,
            });
        }
        Ok(Self {
            location: location.to_owned(),
            elements,
            drivable,
            paint,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expansion_versions_compare_numerically() {
        assert_eq!(parse_version("1.3"), Some((1, 3)));
        assert_eq!(parse_version("1.10"), Some((1, 10)));
        assert_eq!(parse_version("2"), Some((2, 0)));
        assert!(parse_version("1.10").unwrap() > MIN_EXPANSION_VERSION);
        assert!(parse_version("1.2").unwrap() < MIN_EXPANSION_VERSION);
        assert_eq!(parse_version("x.1"), None);
    }

    #[test]
    fn an_old_or_broken_expansion_is_refused_with_the_reason() {
        let old = r#"{"version": "1.2", "node": [], "line": [], "polygon": []}"#;
        let e = NuScenesMap::parse(Path::new("m.json"), "x", old).unwrap_err();
        assert!(e.to_string().contains("1.3 or later"), "{e}");
        let dangling = r#"{"version": "1.3", "node": [], "line": [{"token": "l", "node_tokens": ["n"]}],
            "polygon": [], "road_divider": [{"line_token": "l"}]}"#;
        let e = NuScenesMap::parse(Path::new("m.json"), "x", dangling).unwrap_err();
        assert!(e.to_string().contains("node n"), "{e}");
    }
}
