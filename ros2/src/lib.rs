//! HRMap on ROS 2: the `hrmap-ros2` node, which takes a vehicle's pose and perception rasters
//! from topics, publishes the map's priors at the pose as `nav_msgs/OccupancyGrid`s, and
//! uploads the rasters through the vehicle library. It speaks DDS itself (`ros2-client` on
//! RustDDS), so it needs no ROS installation, and any ROS 2 node on the same domain talks to
//! it. Topics, QoS and parameters: [`node`] and docs/ros2.md. The message layouts: [`msgs`];
//! the conversions: [`convert`].

pub mod convert;
pub mod msgs;
pub mod node;

pub use node::{run, BridgeConfig, BridgeStats, PoseType};

/// What the bridge can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bad message, argument or connection, said in words.
    #[error("{0}")]
    Message(String),
    /// The ROS 2 / DDS layer failed.
    #[error("ROS 2: {0}")]
    Ros(String),
}
