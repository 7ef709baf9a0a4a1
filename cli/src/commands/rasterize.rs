//! `hrmap rasterize`: a vectors JSON file to a local raster `[3, 200, 100]` of 0/1.

use std::path::Path;

use hrmap_core::{rasterize, LocalRaster};

use crate::error::Result;
use crate::formats::read_vectors;

/// Reads `vectors` and rasterizes its elements with `half_width_m`; returns the raster and
/// the number of elements.
pub fn rasterize_file(vectors: &Path, half_width_m: f64) -> Result<(LocalRaster, usize)> {
    let elements = read_vectors(vectors)?;
    Ok((rasterize(&elements, half_width_m)?, elements.len()))
}
