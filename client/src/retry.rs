//! Retries of uploads on transient failures, always with the same upload id (so a retry of an
//! upload the server already committed is acknowledged as a duplicate, never applied twice),
//! and the one jittered exponential backoff that the CLI and the vehicle's upload queue share:
//! a fleet that lost its server at the same moment must not come back in lockstep.

use std::time::Duration;

/// Exponential backoff with "equal jitter": the n-th wait is drawn uniformly from
/// `[c/2, c]` where `c = min(max, initial * 2^n)`, from a generator seeded per instance, so
/// two clients that failed at the same instant retry at different ones while each keeps at
/// least half its nominal wait.
#[derive(Debug, Clone)]
pub struct Backoff {
    nominal: Duration,
    max: Duration,
    rng: fastrand::Rng,
}

impl Backoff {
    /// A backoff starting at `initial` and doubling up to `max`.
    pub fn new(initial: Duration, max: Duration) -> Self {
        Self::with_rng(initial, max, fastrand::Rng::new())
    }

    /// The same with a given generator (reproducible tests).
    pub fn with_rng(initial: Duration, max: Duration, rng: fastrand::Rng) -> Self {
        Self {
            nominal: initial.min(max),
            max,
            rng,
        }
    }

    /// The next wait; the nominal wait doubles after each.
    pub fn next_delay(&mut self) -> Duration {
        let cap = self.nominal;
        self.nominal = (self.nominal * 2).min(self.max);
        let half = cap / 2;
        let spread = (cap - half).as_nanos().min(u128::from(u64::MAX)) as u64;
        half + Duration::from_nanos(self.rng.u64(0..=spread))
    }

    /// The next wait after `error`: [`Backoff::next_delay`], but never shorter than the wait
    /// the server asked for (`retry-after-ms` of a refusal past capacity).
    pub fn next_delay_after(&mut self, error: &ClientError) -> Duration {
        self.next_delay()
            .max(error.retry_after().unwrap_or_default())
    }

    /// The nominal wait of the next delay (its upper bound).
    pub fn nominal(&self) -> Duration {
        self.nominal
    }
}

use crate::connection::{MapConnection, Upload};
use crate::error::{ClientError, Result};
use crate::uploader::EncodedUpload;
use hrmap_proto::UploadAck;

/// How often and how patiently to retry.
#[derive(Debug, Clone, Copy)]
pub struct RetryPolicy {
    /// Attempts in all (at least 1).
    pub attempts: u32,
    /// Nominal wait before the first retry; doubles each time (each wait is jittered, see
    /// [`Backoff`]).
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
    let mut retries = Retries::new(policy);
    loop {
        match conn.upload(upload, compress).await {
            Ok(ack) => return Ok(ack),
            Err(e) => retries.wait_or_fail(e).await?,
        }
    }
}

/// Sends an encoded upload (a raster or a compact update) with retries on transient errors,
/// the same request each time.
pub async fn send_with_retry(
    conn: &mut MapConnection,
    upload: &EncodedUpload,
    policy: RetryPolicy,
) -> Result<UploadAck> {
    let mut retries = Retries::new(policy);
    loop {
        match conn.send_upload(upload.request.clone()).await {
            Ok(ack) => return Ok(ack),
            Err(e) => retries.wait_or_fail(e).await?,
        }
    }
}

/// The attempts of one request under a [`RetryPolicy`].
struct Retries {
    policy: RetryPolicy,
    backoff: Backoff,
    attempt: u32,
}

impl Retries {
    fn new(policy: RetryPolicy) -> Self {
        Self {
            policy,
            backoff: Backoff::new(policy.initial_backoff, policy.max_backoff),
            attempt: 1,
        }
    }

    /// Waits before the next attempt after `error`, or returns it when it is not transient or
    /// the attempts are spent.
    async fn wait_or_fail(&mut self, error: ClientError) -> Result<()> {
        if !error.is_transient() || self.attempt >= self.policy.attempts.max(1) {
            return Err(error);
        }
        tokio::time::sleep(self.backoff.next_delay_after(&error)).await;
        self.attempt += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_double_within_their_jitter_band() {
        let (initial, max) = (Duration::from_millis(50), Duration::from_secs(2));
        let mut b = Backoff::with_rng(initial, max, fastrand::Rng::with_seed(7));
        let mut cap = initial;
        for _ in 0..10 {
            let d = b.next_delay();
            assert!(
                d >= cap / 2 && d <= cap,
                "{d:?} outside [{:?}, {cap:?}]",
                cap / 2
            );
            cap = (cap * 2).min(max);
        }
        assert_eq!(b.nominal(), max);
    }

    #[test]
    fn a_retry_hint_lengthens_the_wait_but_never_shortens_it() {
        let (initial, max) = (Duration::from_millis(50), Duration::from_secs(2));
        let busy = |ms: Option<u64>| ClientError::Status {
            code: tonic::Code::ResourceExhausted,
            message: "server busy".into(),
            retry_after: ms.map(Duration::from_millis),
        };
        let mut b = Backoff::with_rng(initial, max, fastrand::Rng::with_seed(3));
        assert_eq!(
            b.next_delay_after(&busy(Some(500))),
            Duration::from_millis(500)
        );
        // The hint below the backoff's own wait leaves the backoff's (nominal 100 ms now).
        let d = b.next_delay_after(&busy(Some(1)));
        assert!(
            d >= Duration::from_millis(50) && d <= Duration::from_millis(100),
            "{d:?}"
        );
        let d = b.next_delay_after(&busy(None));
        assert!(
            d >= Duration::from_millis(100) && d <= Duration::from_millis(200),
            "{d:?}"
        );
    }

    #[test]
    fn two_clients_failing_together_do_not_retry_together() {
        // Two clients created at the same moment (as a fleet reconnecting after a server
        // restart): their retry instants, the running sums of their waits, all differ.
        let (initial, max) = (Duration::from_millis(50), Duration::from_secs(2));
        let (mut a, mut b) = (Backoff::new(initial, max), Backoff::new(initial, max));
        let (mut ta, mut tb) = (Duration::ZERO, Duration::ZERO);
        let mut instants = Vec::new();
        for _ in 0..8 {
            ta += a.next_delay();
            tb += b.next_delay();
            instants.push((ta, tb));
        }
        assert!(!instants.is_empty());
        for (n, (ta, tb)) in instants.iter().enumerate() {
            assert_ne!(ta, tb, "retry {n} at the same instant");
        }
        // And they spread: after 8 retries the two are apart by a visible margin.
        let (ta, tb) = instants[7];
        assert!(
            ta.abs_diff(tb) > Duration::from_millis(1),
            "{ta:?} vs {tb:?}"
        );
    }
}
