//! The HRMap v1 gRPC API: generated tonic/prost types, and the conversions of poses, tile keys,
//! policies and timestamps between them and the core's domain types, each with a precise error.
//! (The server and the client still build the other messages themselves.)

#![allow(missing_docs)]

/// Generated code of package `hrmap.v1`.
pub mod v1 {
    tonic::include_proto!("hrmap.v1");
}

mod convert;

pub use convert::{
    policy_from_wire, policy_to_wire, pose_from_wire, timestamp_from_wire, ConvertError,
    MAX_TIMESTAMP_NS,
};

/// The encoded file descriptor set of the API, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/hrmap_descriptor.bin"));
