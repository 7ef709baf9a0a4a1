//! The HRMap v1 gRPC API: the generated tonic/prost types (`v1`), the API's messages as domain
//! values (`MapInfo`, `UploadRequest`, `TilesRequest`, ...), and every conversion between the
//! two, each with a precise error. The server and the client speak the domain values and reach
//! the wire through these conversions (`v1::Message::from(value)`, `Value::try_from(message)`);
//! the `v1::` types they name are the generated service's requests and replies passed through.
//! Byte payloads are `Bytes` (no copies).

#![allow(missing_docs)]

/// Generated code of package `hrmap.v1`.
pub mod v1 {
    tonic::include_proto!("hrmap.v1");
}

mod api;
mod convert;

pub use api::{
    CreateMap, ImportChunk, MapInfo, RegionReply, RegionRequest, TileSelector, TileVersions,
    TilesReply, TilesRequest, UploadAck, UploadRequest,
};
pub use prost::bytes::Bytes;

pub use convert::{
    policy_from_wire, policy_to_wire, pose_from_wire, timestamp_from_wire, ConvertError,
    MAX_TIMESTAMP_NS,
};

/// The status metadata key under which a server refusing an upload for load puts the wait it
/// asks for before a retry, in milliseconds (DESIGN.md, load shedding).
pub const RETRY_AFTER_MS_KEY: &str = "retry-after-ms";

/// The encoded file descriptor set of the API, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/hrmap_descriptor.bin"));
