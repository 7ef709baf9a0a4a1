//! `hrmap loadtest`: a load generator for a running server. Simulated vehicles drive a
//! generated street grid and upload what they see (rasterized road elements, so payloads are
//! real-sized), open loop by default (a fixed total rate, latency from the scheduled send, so
//! an overloaded or paused server shows its queueing delay) or closed loop; HDR histograms
//! after a warm-up, a JSON report, a latency plot, and a loss check against the server's
//! count of applied uploads. With `--upload-strategy compact` the vehicles drive at their
//! speed and send what the vehicle library's compactor fuses (the payloads vehicles send);
//! with `--metrics` the servers' CPU time gives the cost per vehicle-km.

pub mod adversary;
pub mod cpu;
mod drive;
mod options;
mod report;
mod run;
mod world;

pub use options::{LoadStrategy, LoadtestOptions, Mode, MAX_SPEED_MPS};
pub use report::{
    write_latency_plot, LatencySummary, LoadReport, UploadCounts, VerifyCounts, LATENCY_PLOT_PX,
};
pub use run::{loadtest, LoadOutcome};
pub use world::{routes, Route, StreetGrid};
