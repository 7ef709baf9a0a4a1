//! The heartbeat and lease task: every heartbeat the node registers itself, counts the live
//! nodes (heartbeat younger than a lease), and runs one lease round for its fair share of the
//! buckets. What it holds goes to the applier with the instant the holding is sure until
//! (the round's start plus the lease: the database expires it no earlier).

use std::time::Instant;

use tokio::sync::watch;

use super::ClusterConfig;
use crate::store::{fair_share, Lease, Store};

/// Taken by a node's lease round and by its checkpoint, whose transactions lock the node's
/// lease rows in different orders (the round updates them, the checkpoint's fence shares
/// them): one at a time, they cannot deadlock. Other nodes' claims skip locked rows.
pub type LeaseRows = std::sync::Arc<tokio::sync::Mutex<()>>;

/// The leases a node holds, as of its last lease round.
#[derive(Debug, Clone)]
pub struct Held {
    /// The leases, by bucket.
    pub leases: Vec<Lease>,
    /// Local time until which they are surely held.
    pub until: Instant,
}

impl Default for Held {
    fn default() -> Self {
        Self {
            leases: Vec::new(),
            until: Instant::now(),
        }
    }
}

/// Runs lease rounds every heartbeat until `stop` flips. A failed round holds on to what the
/// last one granted until it lapses, then sends an empty holding.
pub async fn lease_loop(
    store: Store,
    config: ClusterConfig,
    http: String,
    held: watch::Sender<Held>,
    rows: LeaseRows,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        let started = Instant::now();
        let result = {
            let _rows = rows.lock().await;
            round(&store, &config, &http).await
        };
        match result {
            Ok(leases) => {
                let _ = held.send(Held {
                    leases,
                    until: started + config.lease,
                });
            }
            Err(e) => {
                tracing::warn!(error = %e, "lease round failed");
                if held.borrow().until <= Instant::now() && !held.borrow().leases.is_empty() {
                    let _ = held.send(Held::default());
                }
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(config.heartbeat) => {}
            _ = crate::listener::stopped(&mut stop) => return,
        }
    }
}

async fn round(store: &Store, config: &ClusterConfig, http: &str) -> crate::Result<Vec<Lease>> {
    store
        .heartbeat(&config.node_id, &config.advertise, http)
        .await?;
    let live = store.live_nodes(config.lease).await?;
    store
        .lease_round(&config.node_id, config.lease, fair_share(live.len()))
        .await
}
