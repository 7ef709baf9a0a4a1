//! Fleet replays: simulated vehicles, each a real client (`Vehicle`) talking gRPC to a real
//! server, drive a dataset's trajectories in HRMapNet's order with an oracle perception, and
//! the map the server built is measured against the ground truth. Perception is the oracle or
//! the oracle with noise and localization error (`NoiseOptions`; all zero is the oracle).

mod metrics;
mod noisy;
mod oracle;
mod run;

pub use metrics::{map_iou, MapIou};
pub use noisy::{believed_pose, NoiseOptions, NoisyPerception, Rng};
pub use oracle::OraclePerception;
pub use run::{replay_av2_log, ReplayOptions, ReplayReport};
