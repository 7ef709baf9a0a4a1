//! The file formats the tools read and write: NumPy `.npy` arrays, pose CSV files and
//! vectorized elements as JSON.

pub mod map_file;
pub mod npy;
mod poses;
mod vectors;

pub use poses::{parse_poses, read_poses};
pub use vectors::{parse_vectors, read_vectors};
