//! Several nodes on one PostgreSQL database. Any node takes any request. Upload commits on
//! every node take one database-wide lock, so the log's sequence numbers are its commit order;
//! the tile grid's partitions hash into lease buckets, each merged by the one node holding its
//! lease, which tails the log for the rows of its buckets and checkpoints their tiles under a
//! fence. An upload is acknowledged once the owners of all its buckets have published that they
//! applied it; reads on any node apply the log's suffix to the stored tiles, so they include
//! every acknowledged upload. docs/DESIGN.md, "Cluster", is the contract.
//!
//! - [`partition`]: tile -> bucket.
//! - [`leases`]: the heartbeat and lease task.
//! - [`applier`]: the tail, bucket takeover (replay) and fenced checkpoints.
//! - [`acks`]: waiting for the owners' published applied sequence numbers.
//! - [`reads`]: tiles as of the log's head, on any node.
//! - [`maps`]: the registry kept in step with the maps other nodes create.
//! - [`status`]: `GET /cluster`.

pub mod acks;
pub mod applier;
pub mod leases;
pub mod maps;
pub mod partition;
pub mod reads;
pub mod status;

use std::time::Duration;

/// How a node takes part in a cluster.
#[derive(Debug, Clone)]
pub struct ClusterConfig {
    /// `--node-id`: unique among the nodes of the database.
    pub node_id: String,
    /// `--advertise`: the gRPC address other nodes and clients reach this node at.
    pub advertise: String,
    /// A lease lasts this long after its last renewal (database clock).
    pub lease: Duration,
    /// Time between heartbeats (each renews the leases).
    pub heartbeat: Duration,
    /// Time between polls of the log's head when idle.
    pub poll: Duration,
}

impl ClusterConfig {
    /// Defaults: 3 s leases renewed every second, the log polled every 2 ms.
    pub fn new(node_id: impl Into<String>, advertise: impl Into<String>) -> Self {
        Self {
            node_id: node_id.into(),
            advertise: advertise.into(),
            lease: Duration::from_secs(3),
            heartbeat: Duration::from_secs(1),
            poll: Duration::from_millis(2),
        }
    }
}

/// Checks a node id: 1-64 characters of `[A-Za-z0-9._-]`.
pub fn validate_node_id(id: &str) -> crate::Result<()> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(crate::ServerError::InvalidArgument(format!(
            "node id '{id}': use 1-64 letters, digits, '.', '_' or '-'"
        )))
    }
}
