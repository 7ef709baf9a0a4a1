//! Retries of uploads on transient failures, always with the same upload id (so a retry of an
//! upload the server already committed is acknowledged as a duplicate, never applied twice).

use std::time::Duration;

use crate::connection::{MapConnection, Upload, UploadAck};
use crate::error::Result;

/// How often and how patiently to retry.
#[derive(Debug, Clone, Copy)]
pub struct RetryPolicy {
    /// Attempts in all (at least 1).
    pub attempts: u32,
    /// Wait before the first retry; doubles each time.
    pub initial_backoff: Duration,
    /// Longest wait between attempts.
    pub max_backoff: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            attempts: 8,
            initial_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
        }
    }
}

/// Uploads with retries on transient errors (unreachable, unavailable, internal).
pub async fn upload_with_retry(
    conn: &mut MapConnection,
    upload: &Upload<'_>,
    compress: bool,
    policy: RetryPolicy,
) -> Result<UploadAck> {
    let mut backoff = policy.initial_backoff;
    let mut attempt = 1;
    loop {
        match conn.upload(upload, compress).await {
            Ok(ack) => return Ok(ack),
            Err(e) if e.is_transient() && attempt < policy.attempts.max(1) => {
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(policy.max_backoff);
                attempt += 1;
            }
            Err(e) => return Err(e),
        }
    }
}
