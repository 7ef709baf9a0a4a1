//! Vectorized map elements in the ego frame: what perception predicts and what the rasterizer
//! turns into a local raster. A class is a raster channel (DESIGN.md: 0 = divider,
//! 1 = ped_crossing, 2 = boundary).

use crate::{CoreError, CHANNEL_NAMES};

/// Largest ego coordinate accepted, metres. The window is 60 m x 30 m; anything beyond a few
/// hundred metres is a bug upstream, and the bound keeps every product of coordinates finite.
pub const MAX_EGO_COORD_M: f64 = 1.0e5;

/// The class of a map element, which is also its raster channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ElementClass {
    /// Lane and road dividers (channel 0): polylines.
    Divider,
    /// Pedestrian crossings (channel 1): closed polygons.
    PedCrossing,
    /// Road boundaries (channel 2): polylines.
    Boundary,
}

impl ElementClass {
    /// All classes in channel order.
    pub const ALL: [Self; 3] = [Self::Divider, Self::PedCrossing, Self::Boundary];

    /// The raster channel.
    pub fn channel(self) -> usize {
        self as usize
    }

    /// The class of a channel.
    pub fn from_channel(k: usize) -> Result<Self, CoreError> {
        Self::ALL
            .get(k)
            .copied()
            .ok_or_else(|| CoreError::InvalidElement {
                index: None,
                reason: format!(
                    "class id {k} is not one of 0 (divider), 1 (ped_crossing), 2 (boundary)"
                ),
            })
    }

    /// The name used on the wire and in files: `divider`, `ped_crossing`, `boundary`.
    pub fn name(self) -> &'static str {
        CHANNEL_NAMES[self.channel()]
    }

    /// Parses a name as written by [`ElementClass::name`].
    pub fn from_name(name: &str) -> Result<Self, CoreError> {
        Self::ALL
            .into_iter()
            .find(|c| c.name() == name)
            .ok_or_else(|| CoreError::InvalidElement {
                index: None,
                reason: format!(
                    "unknown class '{name}' (expected divider, ped_crossing or boundary)"
                ),
            })
    }

    /// Whether the element is a closed polygon (last point joined to the first).
    pub fn is_closed(self) -> bool {
        self == Self::PedCrossing
    }
}

impl std::fmt::Display for ElementClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One vectorized element: a class and its points `[x, y]` in ego metres (x forward, y left).
#[derive(Debug, Clone, PartialEq)]
pub struct MapElement {
    /// Class (raster channel).
    pub class: ElementClass,
    /// Points in ego metres; a ped crossing's last point joins its first.
    pub points_ego_m: Vec<[f64; 2]>,
}

/// One element in the map frame: a class and its points `[x, y]` in map metres (the form a
/// dataset's ground truth takes before a pose turns it into [`MapElement`]s in the ego frame).
#[derive(Debug, Clone, PartialEq)]
pub struct MapFrameElement {
    /// Class (raster channel).
    pub class: ElementClass,
    /// Points in map metres; a ped crossing's last point joins its first.
    pub points_map_m: Vec<[f64; 2]>,
}

impl MapFrameElement {
    /// An element from a class and map-frame points.
    pub fn new(class: ElementClass, points_map_m: Vec<[f64; 2]>) -> Self {
        Self {
            class,
            points_map_m,
        }
    }
}

impl MapElement {
    /// An element from a class and points.
    pub fn new(class: ElementClass, points_ego_m: Vec<[f64; 2]>) -> Self {
        Self {
            class,
            points_ego_m,
        }
    }

    /// Checks the element: at least two points, every coordinate finite and within
    /// [`MAX_EGO_COORD_M`]. Repeated points are allowed (a zero-length segment covers the
    /// pixels within the half width of its point).
    pub fn validate(&self) -> Result<(), CoreError> {
        let bad = |reason: String| CoreError::InvalidElement {
            index: None,
            reason,
        };
        if self.points_ego_m.len() < 2 {
            return Err(bad(format!(
                "a {} needs at least 2 points, got {}",
                self.class,
                self.points_ego_m.len()
            )));
        }
        for (p, pt) in self.points_ego_m.iter().enumerate() {
            for (axis, v) in ["x", "y"].into_iter().zip(pt) {
                if !v.is_finite() {
                    return Err(bad(format!("point {p}: {axis} is not finite ({v})")));
                }
                if v.abs() > MAX_EGO_COORD_M {
                    return Err(bad(format!(
                        "point {p}: {axis} = {v} m is beyond +-{MAX_EGO_COORD_M} m of the ego"
                    )));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_channels_round_trip() {
        for c in ElementClass::ALL {
            assert_eq!(ElementClass::from_name(c.name()).unwrap(), c);
            assert_eq!(ElementClass::from_channel(c.channel()).unwrap(), c);
        }
        assert!(ElementClass::from_name("lane").is_err());
        assert!(ElementClass::from_channel(3).is_err());
    }

    #[test]
    fn validation_names_the_problem() {
        let e = MapElement::new(ElementClass::Divider, vec![[0.0, 0.0]]);
        assert!(e
            .validate()
            .unwrap_err()
            .to_string()
            .contains("at least 2 points"));
        let e = MapElement::new(ElementClass::Boundary, vec![[0.0, 0.0], [f64::NAN, 1.0]]);
        assert!(e
            .validate()
            .unwrap_err()
            .to_string()
            .contains("point 1: x is not finite"));
        let e = MapElement::new(ElementClass::Boundary, vec![[0.0, 0.0], [1.0, 1e9]]);
        assert!(e.validate().unwrap_err().to_string().contains("beyond"));
        let e = MapElement::new(ElementClass::PedCrossing, vec![[1.0, 1.0], [1.0, 1.0]]);
        assert!(e.validate().is_ok());
    }
}
