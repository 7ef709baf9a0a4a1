//! Dataset metadata shared by the readers and the replays.

pub mod av2_map;
pub mod av2_poses;
pub mod nuscenes_splits;
