//! Pure core of HRMap: the normative grids and frames of `docs/DESIGN.md`, tiles, the S+/S-
//! merge policies, retrieval of the local prior, the query prior, the rasterizer of vectorized
//! elements, Chamfer-AP evaluation, bit-packing and bounded codecs.
//!
//! Nothing here does I/O: no async runtime, no database, no network. The server and the client
//! only adapt these functions, so both sides compute bit-for-bit the same map.
//!
//! ```
//! use hrmap_core::{LocalRaster, Policy, Pose2, TileMap};
//!
//! let mut map = TileMap::new(Policy::paper());
//! let pose = Pose2::new(12.0, -40.0, 0.3).unwrap();
//! let mut raster = LocalRaster::zeros();
//! raster.set(0, 100, 50, 1); // a divider pixel at the ego position
//! map.apply_upload(&pose, &raster.pixel_masks(), 1);
//! let local = map.local_values(&pose);
//! assert_eq!(local.get(0, 100, 50), 30); // S+ = 30 after one sighting
//! ```

mod clip;
mod codec;
mod compact;
mod compact_code;
mod element;
mod error;
mod eval;
mod footprint;
pub mod fresh;
mod fused;
mod grid;
mod line_merge;
mod merge;
#[cfg(target_arch = "x86_64")]
mod merge_avx2;
mod policy;
mod pose;
mod prior;
mod query;
mod rangecode;
mod raster;
mod rasterize;
mod region;
mod region_raster;
mod retrieve;
#[cfg(target_arch = "x86_64")]
mod simd;
pub mod testing;
mod tile;
mod tile_index;
mod tilemap;
mod update;
mod vector_window;
mod vectorize;
mod vectorize_outline;
mod window_index;

pub use clip::{clip_polygon, clip_polyline, clip_to_window};
pub use codec::{compress, decode_raster_payload, decompress_bounded, decompress_exact};
pub use compact::{
    identity_op, visit_window, window_reach, CompactCost, CompactTile, CompactUpdate, FusedTile,
    COMPACT_FORMAT, COMPACT_FORMAT_CODED, COMPACT_FORMAT_LISTED, COST_FLOOR, COST_PER_BYTE,
    LISTED_PER_UNIT, MAX_COMPACT_BODY, MAX_COMPACT_TILES, MAX_PALETTE, TILE_COST,
};
pub use element::{ElementClass, MapElement, MapFrameElement, MAX_EGO_COORD_M};
pub use error::CoreError;
pub use eval::{
    chamfer_ap, chamfer_distance, resample_polyline, ApReport, EvalFrame, EvalGt, EvalPred,
    EVAL_SAMPLES,
};
pub use footprint::{FootprintPose, MAX_FOOTPRINT_POSES};
pub use fresh::Voter;
pub use fused::{FusedOp, MAX_FUSED_ADD};
pub use grid::{
    f64_int_bits, fast_floor, floor_div_res, floor_div_res_approx, floor_div_res_approx_f64,
    local_col_centre_y_m, local_row_centre_x_m, PixelIndex, TileKey, CHANNELS, CHANNEL_NAMES,
    LOCAL_COLS, LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, LOCAL_ROWS, RES_M, TILE_PX,
};
pub use line_merge::{merge_polylines, MERGE_TOLERANCE_M};
pub use merge::{footprint_tiles, merge_into_tile, merge_into_tile_baseline};
pub use policy::{ByteOp, MergeLut, Policy, PolicyKind, PolicyParams};
pub use pose::{Pose2, MAX_ABS_COORD_M, MAX_ABS_YAW_RAD};
pub use prior::Priors;
pub use query::{QueryPrior, PAD_CELL, QUERY_CELLS, QUERY_COLS, QUERY_RES_M, QUERY_ROWS};
pub use raster::{LocalRaster, LocalValues, PixelMasks, LOCAL_LEN, PACKED_LEN};
pub use rasterize::{rasterize, Rasterizer, DEFAULT_HALF_WIDTH_M, MAX_HALF_WIDTH_M};
pub use region::{read_region, region_tiles, tiles_around, MAX_REGION_PIXELS};
pub use region_raster::rasterize_region;
pub use retrieve::{covering_tiles, retrieve_local, retrieve_local_into, TileSource};
pub use tile::{Tile, TILE_BYTES, TILE_PLANE};
pub use tile_index::{IndexRun, TileIndex};
pub use tilemap::TileMap;
pub use update::Update;
pub use vector_window::VectorIndex;
pub use vectorize::{vectorize_region, VectorElement, VectorizeParams};
pub use window_index::{WindowIndex, WINDOW_REACH_M};

/// Result type of this crate.
pub type Result<T, E = CoreError> = std::result::Result<T, E>;
