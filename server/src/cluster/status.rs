//! `GET /cluster` on any node: the nodes registered (address, heartbeat age, applied sequence
//! number, lag behind the log's head, buckets held) and every bucket's holder, epoch,
//! readiness and checkpoint, as JSON, read from the database.

use serde::Serialize;

use crate::error::Result;
use crate::store::{BucketRow, Store};

/// One node in `GET /cluster`.
#[derive(Debug, Serialize)]
pub struct NodeStatus {
    /// `--node-id`.
    pub node_id: String,
    /// `--advertise`.
    pub advertise: String,
    /// Its HTTP address.
    pub http: String,
    /// Seconds since its last heartbeat.
    pub heartbeat_age_s: f64,
    /// Whether its heartbeat is younger than a lease.
    pub live: bool,
    /// Every upload up to this is applied to its ready buckets.
    pub applied_seq: u64,
    /// The log's head minus `applied_seq`.
    pub lag_seq: u64,
    /// The buckets it holds (unexpired), ascending.
    pub buckets: Vec<u32>,
    /// How many of them are ready.
    pub ready_buckets: usize,
}

/// One bucket in `GET /cluster`.
#[derive(Debug, Serialize)]
pub struct BucketStatus {
    /// Bucket.
    pub bucket: u32,
    /// Holder of an unexpired lease (None: free or expired).
    pub node_id: Option<String>,
    /// Fencing token.
    pub epoch: u64,
    /// Whether the holder has replayed it.
    pub ready: bool,
    /// Its checkpoint watermark.
    pub checkpoint_seq: u64,
}

/// The whole answer.
#[derive(Debug, Serialize)]
pub struct ClusterStatus {
    /// The node answering.
    pub this_node: String,
    /// The log's head.
    pub head_seq: u64,
    /// Buckets without a live ready holder (0 when every partition is served).
    pub unowned_buckets: usize,
    /// Nodes, by id.
    pub nodes: Vec<NodeStatus>,
    /// Buckets, ascending.
    pub buckets: Vec<BucketStatus>,
}

/// Reads the status; `lease_s` is the liveness bound of a heartbeat.
pub async fn read(store: &Store, this_node: &str, lease_s: f64) -> Result<ClusterStatus> {
    let head = store.max_seq().await?;
    let rows: Vec<BucketRow> = store.buckets().await?;
    let nodes = store.all_nodes().await?;
    let nodes = nodes
        .into_iter()
        .map(|(n, applied_seq)| {
            let held: Vec<&BucketRow> = rows
                .iter()
                .filter(|r| r.live && r.node_id.as_deref() == Some(n.node_id.as_str()))
                .collect();
            NodeStatus {
                live: n.heartbeat_age_s < lease_s,
                lag_seq: head.saturating_sub(applied_seq),
                buckets: held.iter().map(|r| r.bucket).collect(),
                ready_buckets: held.iter().filter(|r| r.ready).count(),
                node_id: n.node_id,
                advertise: n.advertise,
                http: n.http,
                heartbeat_age_s: n.heartbeat_age_s,
                applied_seq,
            }
        })
        .collect();
    let buckets: Vec<BucketStatus> = rows
        .into_iter()
        .map(|r| BucketStatus {
            bucket: r.bucket,
            node_id: r.node_id.filter(|_| r.live),
            epoch: r.epoch,
            ready: r.ready && r.live,
            checkpoint_seq: r.checkpoint_seq,
        })
        .collect();
    Ok(ClusterStatus {
        this_node: this_node.to_owned(),
        head_seq: head,
        unowned_buckets: buckets.iter().filter(|b| !b.ready).count(),
        nodes,
        buckets,
    })
}
