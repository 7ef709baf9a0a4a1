//! The `hrmap` CLI's commands as library functions (the binary only parses arguments).

mod local_map;
mod region;
mod upload;

pub use local_map::local_map;
pub use region::region;
pub use upload::{read_rasters, upload_files, UploadOptions, UploadSummary};
