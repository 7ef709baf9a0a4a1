//! The one error type of the GIS crate.

/// Everything that can be wrong with an anchor or a transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GisError {
    /// An anchor spec that does not parse, or a value out of its range.
    #[error("anchor {spec:?}: {reason}")]
    InvalidAnchor {
        /// The spec as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An EPSG code the projection library does not know.
    #[error("unknown EPSG code {0} (not in the EPSG definitions proj4rs carries)")]
    UnknownEpsg(u32),
    /// An EPSG code of a CRS that is not projected in metres.
    #[error("EPSG:{code} is not a projected CRS in metres ({definition}); an anchor needs one")]
    NotProjectedMetres {
        /// The code.
        code: u16,
        /// Its PROJ definition.
        definition: String,
    },
    /// A preset name that is not one of [`crate::PRESETS`].
    #[error("unknown anchor preset {name:?}; presets: {known}")]
    UnknownPreset {
        /// The name given.
        name: String,
        /// The names there are.
        known: String,
    },
    /// A box that does not parse, is not finite, inverted or empty.
    #[error("bbox {bbox:?}: {reason}")]
    InvalidBbox {
        /// The box as given.
        bbox: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The projection library refused a definition or a point.
    #[error("projection: {0}")]
    Projection(String),
}
