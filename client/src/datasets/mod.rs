//! Dataset metadata shared by the readers and the replays.

pub mod nuscenes_splits;
