//! `--adversaries N`: callers that send, as fast as each can (the next when the last is
//! answered), the costliest compact update the server accepts for its size, each under a new
//! vehicle id (so no per-vehicle budget applies: the worst case of an unauthenticated server),
//! to a map of their own, while the vehicles upload. What they cost the server per byte, and
//! what they do to the vehicles' latency, is what `--metrics` and the report then show.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use hrmap_client::connection::UploadRequest;
use hrmap_client::{ClientError, MapConnection};
use hrmap_core::{
    identity_op, CompactCost, CompactTile, CompactUpdate, FusedOp, Policy, Pose2, TileIndex,
    TileKey, MAX_COMPACT_TILES, TILE_BYTES,
};
use serde::Serialize;
use tokio::time::Instant;

use crate::error::Result;

/// What the adversaries sent and what became of it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct AdversaryCounts {
    /// Adversaries.
    pub callers: usize,
    /// Updates sent.
    pub sent: u64,
    /// Accepted (stored and applied).
    pub accepted: u64,
    /// Refused as costing more than their size allows (INVALID_ARGUMENT).
    pub refused_invalid: u64,
    /// Refused for load (RESOURCE_EXHAUSTED: the decode pool full, a budget spent).
    pub refused_exhausted: u64,
    /// Any other outcome.
    pub failed: u64,
    /// Payload bytes sent (the compressed updates).
    pub payload_bytes: u64,
    /// Request bytes sent (protobuf encoding).
    pub request_bytes: u64,
    /// The update's cost, units.
    pub update_cost_units: u64,
    /// The update's payload, bytes.
    pub update_payload_bytes: u64,
}

/// The costliest compact update `policy`'s map accepts for its size: [`MAX_COMPACT_TILES`]
/// tiles (their fixed cost is always allowed), each listing every other pixel from its start
/// with the same operation (runs of one pixel, nearly free to code), as many runs as the
/// per-request bound allows for the payload that results.
pub fn worst_case_update(policy: &Policy) -> (Vec<u8>, CompactCost) {
    let (identity, hit) = (identity_op(policy), FusedOp::of_update(policy, true));
    let build = |runs: usize| {
        let per_tile = runs.div_ceil(MAX_COMPACT_TILES).clamp(1, TILE_BYTES / 2);
        let tiles = (0..MAX_COMPACT_TILES)
            .map(|t| {
                let mut index = vec![0u8; TILE_BYTES].into_boxed_slice();
                for r in 0..per_tile {
                    index[2 * r] = 1;
                }
                CompactTile {
                    key: TileKey::new(t as i32, 0),
                    palette: vec![identity, hit],
                    index: TileIndex::Dense(index),
                }
            })
            .collect();
        let payload = CompactUpdate {
            tiles,
            footprint: Vec::new(),
        }
        .encode(19);
        let cost = CompactUpdate::cost(&payload).expect("a payload just encoded");
        (payload, cost)
    };
    // The most runs within the bound for the payload they make (the payload grows far slower
    // than the runs): a binary search, the bound being monotone enough here for its result
    // to be checked below.
    let (mut lo, mut hi) = (1usize, MAX_COMPACT_TILES * TILE_BYTES / 2);
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        let (payload, cost) = build(mid);
        if cost.within_bound(payload.len()) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    build(lo)
}

/// The shared counters of a run's adversaries.
#[derive(Default)]
pub struct Adversaries {
    sent: AtomicU64,
    accepted: AtomicU64,
    refused_invalid: AtomicU64,
    refused_exhausted: AtomicU64,
    failed: AtomicU64,
    payload_bytes: AtomicU64,
    request_bytes: AtomicU64,
}

impl Adversaries {
    /// Sends `payload` to `map` over `conn` as adversary `caller` until `end`.
    pub async fn run(
        &self,
        mut conn: MapConnection,
        map: String,
        caller: usize,
        payload: Vec<u8>,
        end: Instant,
    ) {
        let payload = hrmap_client::connection::Bytes::from(payload);
        let mut n = 0u64;
        while Instant::now() < end {
            let request = UploadRequest {
                map: map.clone(),
                vehicle_id: format!("adversary-{caller}-{n}"),
                upload_id: format!("adversary-{caller}-{n}-{}", std::process::id()),
                timestamp_ns: n as i64,
                pose: Pose2::new(0.0, 0.0, 0.0).expect("a valid pose"),
                raster: payload.clone(),
                zstd: true,
                compact: true,
            };
            n += 1;
            self.sent.fetch_add(1, Ordering::Relaxed);
            self.payload_bytes
                .fetch_add(payload.len() as u64, Ordering::Relaxed);
            self.request_bytes
                .fetch_add(request.encoded_len() as u64, Ordering::Relaxed);
            let counter = match conn.send_upload(request).await {
                Ok(_) => &self.accepted,
                Err(ClientError::Status {
                    code: tonic::Code::InvalidArgument,
                    ..
                }) => &self.refused_invalid,
                Err(ClientError::Status {
                    code: tonic::Code::ResourceExhausted,
                    ..
                }) => &self.refused_exhausted,
                Err(_) => &self.failed,
            };
            counter.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The counts, for `callers` adversaries sending an update of `cost` in `payload_len`
    /// bytes.
    pub fn counts(&self, callers: usize, cost: CompactCost, payload_len: usize) -> AdversaryCounts {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        AdversaryCounts {
            callers,
            sent: get(&self.sent),
            accepted: get(&self.accepted),
            refused_invalid: get(&self.refused_invalid),
            refused_exhausted: get(&self.refused_exhausted),
            failed: get(&self.failed),
            payload_bytes: get(&self.payload_bytes),
            request_bytes: get(&self.request_bytes),
            update_cost_units: cost.units,
            update_payload_bytes: payload_len as u64,
        }
    }
}

/// Starts `callers` adversaries on `map` (created with `policy` when missing) over `conns`
/// (round robin), sending from `from` (the end of the warm-up, so that what they send and
/// the servers' CPU cover the same interval) until `end`.
pub async fn start(
    conns: &[MapConnection],
    map: &str,
    policy: &Policy,
    callers: usize,
    (from, end): (Instant, Instant),
) -> Result<(
    Arc<Adversaries>,
    tokio::task::JoinSet<()>,
    CompactCost,
    usize,
)> {
    super::run::create_map_if_missing(&mut conns[0].clone(), map, policy).await?;
    let (payload, cost) = worst_case_update(policy);
    let len = payload.len();
    let shared = Arc::new(Adversaries::default());
    let mut tasks = tokio::task::JoinSet::new();
    for caller in 0..callers {
        let (shared, conn) = (shared.clone(), conns[caller % conns.len()].clone());
        let (map, payload) = (map.to_owned(), payload.clone());
        tasks.spawn(async move {
            tokio::time::sleep_until(from).await;
            shared.run(conn, map, caller, payload, end).await
        });
    }
    Ok((shared, tasks, cost, len))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worst_case_is_within_the_bound_and_at_it() {
        let (payload, cost) = worst_case_update(&Policy::recommended());
        assert_eq!(cost.tiles, MAX_COMPACT_TILES);
        assert!(
            cost.within_bound(payload.len()),
            "{cost:?} in {} B",
            payload.len()
        );
        // Close to the bound: a tenth more runs would pass it.
        assert!(
            cost.beyond_tiles() * 10 >= CompactCost::bound(payload.len()) * 9,
            "{cost:?} in {} B",
            payload.len()
        );
        CompactUpdate::decode(&payload).unwrap();
    }
}
