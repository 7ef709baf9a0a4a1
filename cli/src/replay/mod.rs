//! Fleet replays: simulated vehicles, each a real client (`Vehicle`) talking gRPC to a real
//! server, drive a dataset's trajectories in HRMapNet's order (retrieve priors, perceive,
//! rasterize, upload); the map the server builds is measured against the ground truth while
//! they drive and at the end, and per-frame predictions are scored with Chamfer AP.
//! Perception is the oracle, the oracle with noise and localization error (`NoiseOptions`;
//! all zero is the oracle), or an ONNX model.

mod adversary;
pub mod camera;
mod change;
mod ground_truth;
mod metrics;
mod noisy;
mod official;
mod options;
mod oracle;
mod perception;
mod plot;
mod regions;
mod report;
mod run;
mod source;
mod traversals;
mod vector_ap;
mod vector_plot;
mod vehicle;

pub use adversary::{Adversary, AdversaryKind, AttackMeasure};
pub use change::Change;
pub use metrics::{covered, IouCounts, MapIou};
pub use noisy::{believed_pose, seeded, LocalizationError, NoiseOptions, NoisyPerception, Rng};
pub use official::{compare_official, ClassAgreement, OfficialComparison, OfficialMap};
pub use options::{PassPlan, ReplayOptions, AP_THRESHOLDS_M};
pub use oracle::OraclePerception;
pub use perception::{ReplayPerception, Scored};
pub use plot::{
    register_font, write_iou_chart, write_map_vs_gt, write_png, Checkpoint, MapPicture,
    IOU_CHART_PX,
};
pub use regions::{measure, regions, Region};
pub use report::{PassMeasure, ReplayAp, ReplayOutcome, ReplayReport, VehicleBytes, VehicleLoop};
pub use run::replay;
pub use source::{av2_source, nuscenes_source, ReplaySource};
pub use traversals::PixelRecovery;
