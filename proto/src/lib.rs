//! The HRMap v1 gRPC API: generated tonic/prost types, and every conversion between them and
//! the core's domain types. Generated types stop here; domain code sees core types.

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
