//! The HRMap tools: what the `hrmap` command line runs on top of the vehicle library
//! (`hrmap-client`). Nothing here is linked into a vehicle.
//!
//! - [`commands`]: each `hrmap` subcommand as a library function (the binary parses the
//!   arguments and prints what they return), and the launcher of a local `hrmap-server`.
//! - [`formats`]: `.npy` arrays, pose CSV files, vectorized elements as JSON.
//! - [`datasets`]: readers of nuScenes and Argoverse 2 in their own file formats, and the
//!   trajectories and ground-truth elements they yield.
//! - [`loadtest`]: `hrmap loadtest`, a load generator with a loss check.
//! - [`progress`]: progress bars of long runs.
//! - [`replay`]: fleet replays (simulated vehicles, each a real client, against a real
//!   server), their metrics, plots and progress display.

pub mod commands;
mod connect;
pub mod datasets;
mod error;
pub mod formats;
pub mod fuzzing;
pub mod loadtest;
pub mod progress;
pub mod replay;

pub use connect::{connect, options as connect_options, set_options};
pub use error::{CliError, Result};
