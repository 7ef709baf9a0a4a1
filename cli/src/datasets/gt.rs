//! Ground-truth map elements in a dataset's map frame (AV2's city frame, a nuScenes
//! location's map frame), the form every reader reduces its map to.

use hrmap_core::ElementClass;

/// A GT element in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CityElement {
    /// Class.
    pub class: ElementClass,
    /// Points, map-frame metres (a ped crossing's last point joins its first).
    pub points: Vec<[f64; 2]>,
}
