//! Dataset readers (Argoverse 2 sensor logs and forecasting scenarios, nuScenes) and the
//! metadata the replays share.

pub mod av2_map;
pub mod av2_poses;
pub mod av2_scenario;
mod columns;
pub mod files;
pub mod guard;
pub mod nuscenes;
mod nuscenes_map;
pub mod nuscenes_splits;
pub mod outline;
pub mod trajectory;
pub mod world;
