//! Dataset metadata shared by the readers and the replays.

pub mod av2_map;
pub mod nuscenes_splits;
