//! The `hrmap` CLI's commands as library functions (the binary parses the arguments and
//! prints what they return).

mod eval;
mod export_vectors;
mod infer;
mod local_map;
mod local_server;
mod map_transfer;
mod prior;
mod rasterize;
mod region;
mod render;
mod render_preview;
mod upload;

pub use eval::{eval_file, evaluate};
pub use export_vectors::{
    export_raster, export_region, export_vectors, BboxM, ExportRegion, PixelBox, VectorExport,
    MAX_EXPORT_PIXELS,
};
pub use infer::{
    execution, infer, inspect, FramePredictions, InferOptions, PredictedElement, Predictions,
};
pub use local_map::local_map;
pub use local_server::LocalServer;
pub use map_transfer::{export_map, import_map, Exported, EXPORT_ROUNDS, IMPORT_MESSAGE_BYTES};
pub use prior::{priors, PriorArrays};
pub use rasterize::rasterize_file;
pub use region::region;
pub use render::{
    check as render_check, poses_every, render_dataset, RenderOptions, RenderSummary,
};
pub use upload::{read_rasters, upload_files, UploadOptions, UploadSummary};

/// The committed trained weights (the tiny config trained on rendered data by
/// `scripts/train-rendered`), relative to the repository root: the default of `hrmap infer
/// --model` and of `hrmap replay --perception model`. `model/hrmapnet-tiny.onnx` (random
/// weights) stays the I/O contract's reference.
pub const TRAINED_MODEL: &str = "model/hrmapnet-tiny-rendered.onnx";
