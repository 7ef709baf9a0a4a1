//! HRMap for GIS tools. Georeference: an [`Anchor`] places a map's metric frame (x, y in
//! metres, the frame of `docs/DESIGN.md`) on the Earth, the known origins of the datasets'
//! cities are [`PRESETS`], and a [`Projector`] takes map points to a projected CRS and to WGS84
//! longitude and latitude with proj4rs (a Rust port of PROJ.4 carrying the EPSG definitions).
//! Formats: the vector map as GeoJSON ([`vectors_geojson`]), the raster as a Cloud Optimized
//! GeoTIFF ([`region_cog`]).
//!
//! ```
//! use hrmap_gis::{Anchor, Projector};
//!
//! let anchor: Anchor = "preset:nuscenes/boston-seaport".parse().unwrap();
//! let p = Projector::new(&anchor).unwrap();
//! let [lon, lat] = p.map_to_lon_lat([0.0, 0.0]).unwrap();
//! assert!((lat - 42.336849169438615).abs() < 1e-12 && (lon + 71.05785369873047).abs() < 1e-12);
//! ```

mod anchor;
mod bbox;
mod error;
mod geojson;
mod geotiff;
mod presets;
mod projector;

pub use anchor::{Anchor, AnchorCrs, Earth, SPHERE_RADIUS_M};
pub use bbox::BboxM;
pub use error::GisError;
pub use geojson::{vectors_geojson, VectorsMeta, LOCAL_CRS_WKT};
pub use geotiff::{region_cog, COG_TILE};
pub use presets::{Preset, PRESETS};
pub use projector::Projector;

/// Result type of this crate.
pub type Result<T, E = GisError> = std::result::Result<T, E>;
