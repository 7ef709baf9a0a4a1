//! While the request path's last commit failed, try a small write every second: the first that
//! commits marks it healthy again, so `/readyz` returns to 200 without a restart (and without
//! waiting for an upload that a load balancer would not send) once the disk has room.
//! Checkpoints need no probe: their loop retries them every interval.

use std::time::Duration;

use tokio::sync::watch;

use crate::store::{Store, Writer};

/// Time between probes while the store is failing.
const PROBE_INTERVAL: Duration = Duration::from_secs(1);

/// Probes until `stop` turns true.
pub async fn probe_loop(store: Store, mut stop: watch::Receiver<bool>) {
    loop {
        tokio::select! {
            _ = tokio::time::sleep(PROBE_INTERVAL) => {}
            _ = crate::listener::stopped(&mut stop) => return,
        }
        if store.health().is_failing(Writer::Requests) {
            if let Err(e) = store.probe().await {
                tracing::debug!(error = %e, "store probe failed");
            }
        }
    }
}
