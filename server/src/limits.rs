//! Per-vehicle limits on uploads: a token bucket per vehicle id (`--vehicle-rate` uploads a
//! second, `--vehicle-burst` at once; past it `RESOURCE_EXHAUSTED` with `retry-after-ms`),
//! and a plausibility check of motion (`--max-speed-mps`): an upload whose pose is further
//! from the same vehicle's latest one (by timestamp) than the speed allows over the elapsed
//! time, plus [`POSE_SLACK_M`], is `FAILED_PRECONDITION`. Both are off unless configured.
//! A second token bucket per vehicle holds its budget of compact-update work
//! (`--vehicle-compact-rate` cost units a second, `--vehicle-compact-burst` at once; on by
//! default): each compact upload is charged its cost ([`hrmap_core::CompactUpdate::cost`])
//! before it is decoded, and refused with `RESOURCE_EXHAUSTED` and `retry-after-ms` when the
//! bucket holds less. One more bucket, for the whole server (`--compact-rate`), bounds the
//! compact-update work of all vehicles together: callers that take a new vehicle id for each
//! upload (an open server) find a fresh budget each time, but not a fresh server-wide one.
//! An upload is charged to both or to neither. The state is per process (a cluster node checks
//! the uploads it receives).

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

use hrmap_core::Pose2;

use crate::error::{Result, ServerError};

/// Distance a pose may jump beyond what the speed allows (localization corrections), metres.
pub const POSE_SLACK_M: f64 = 5.0;

/// The server-wide compact budget's default rate per core (`--compact-rate` unset), cost units
/// a second. Measured here (docs/results.md): vehicles' compact uploads on a first pass cost
/// about 106,000 units and 18 ms of server CPU a kilometre (6 million units a core-second,
/// everything included), so honest compact uploads may take about a third of each core;
/// adversaries sending the costliest accepted updates under fresh vehicle ids as fast as
/// they can took, held to it, about 0.3 of each core of a 2-core server.
pub const COMPACT_RATE_PER_CORE: f64 = 2_000_000.0;

/// The shortest and longest delay before a refusal for a spent compact budget is answered.
pub const REFUSAL_DELAY_MS: (u64, u64) = (10, 250);

/// How long to hold the answer to a compact upload refused for a spent budget: its
/// `retry-after-ms` within [`REFUSAL_DELAY_MS`]. Refusals cost no decoding, but a caller that
/// sends again the moment it is refused (an attacker; a client that ignores the hint) would
/// make them a load of their own (about 130 µs of server CPU each here); held, they cost a
/// timer and the caller's stream (bounded by `--max-streams-per-connection`).
pub fn refusal_delay(e: &ServerError) -> std::time::Duration {
    let ms = match e {
        ServerError::CompactBudget { retry_after_ms, .. }
        | ServerError::ServerCompactBudget { retry_after_ms, .. } => *retry_after_ms,
        _ => 0,
    };
    std::time::Duration::from_millis(ms.clamp(REFUSAL_DELAY_MS.0, REFUSAL_DELAY_MS.1))
}

/// Vehicles tracked before the table is cleared (a bound on memory).
const MAX_VEHICLES: usize = 1_000_000;

/// The limits (each None: off).
#[derive(Debug, Clone, Copy, Default)]
pub struct LimitConfig {
    /// Uploads per second per vehicle, and the burst.
    pub rate: Option<(f64, f64)>,
    /// Fastest plausible speed, m/s.
    pub max_speed_mps: Option<f64>,
    /// Compact-update cost units per second per vehicle, and the burst.
    pub compact: Option<(f64, f64)>,
    /// Compact-update cost units per second for the whole server, and the burst.
    pub server_compact: Option<(f64, f64)>,
}

/// A token bucket: what it holds, as of when it was last refilled.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    refilled: Instant,
}

impl Bucket {
    /// Refills at `rate` a second since the last refill, up to `burst`.
    fn refill(&mut self, rate: f64, burst: f64, now: Instant) {
        self.tokens =
            (self.tokens + rate * now.duration_since(self.refilled).as_secs_f64()).min(burst);
        self.refilled = now;
    }

    /// A bucket holding `burst` as of `now`.
    fn full(burst: f64, now: Instant) -> Self {
        Self {
            tokens: burst,
            refilled: now,
        }
    }

    /// Milliseconds (at least 1) until it holds `need` at `rate`.
    fn wait_ms(&self, need: f64, rate: f64) -> u64 {
        ((need - self.tokens) / rate * 1000.0).ceil().max(1.0) as u64
    }

    /// Refills it, then, when it holds less than `units`, the milliseconds until it holds them
    /// (or its whole `burst`, when `units` is more); nothing is taken.
    fn shortfall_ms(&mut self, units: f64, rate: f64, burst: f64, now: Instant) -> Option<u64> {
        self.refill(rate, burst, now);
        (self.tokens < units).then(|| self.wait_ms(units.min(burst), rate))
    }
}

#[derive(Debug)]
struct Vehicle {
    uploads: Bucket,
    last: Option<(i64, f64, f64)>,
}

/// The limits and their state.
#[derive(Debug, Default)]
pub struct VehicleLimits {
    config: LimitConfig,
    vehicles: Mutex<HashMap<(i64, String), Vehicle>>,
    budgets: Mutex<HashMap<(i64, String), Bucket>>,
    server_budget: Mutex<Option<Bucket>>,
}

impl VehicleLimits {
    /// Limits with `config`.
    pub fn new(config: LimitConfig) -> Self {
        Self {
            config,
            vehicles: Mutex::new(HashMap::new()),
            budgets: Mutex::new(HashMap::new()),
            server_budget: Mutex::new(None),
        }
    }

    /// Charges `cost` units of compact-update work to `vehicle` on map `map_id` and to the
    /// server's budget, or says how long to wait (charging neither).
    pub fn charge_compact(&self, map_id: i64, vehicle: &str, cost: u64) -> Result<()> {
        let now = Instant::now();
        let units = cost as f64;
        let mut budgets = self.budgets.lock().unwrap_or_else(|e| e.into_inner());
        let mut vehicle_bucket = None;
        if let Some((rate, burst)) = self.config.compact {
            if budgets.len() >= MAX_VEHICLES {
                budgets.clear();
            }
            let b = budgets
                .entry((map_id, vehicle.to_owned()))
                .or_insert(Bucket::full(burst, now));
            if let Some(retry_after_ms) = b.shortfall_ms(units, rate, burst, now) {
                return Err(ServerError::CompactBudget {
                    vehicle: vehicle.to_owned(),
                    cost,
                    rate,
                    retry_after_ms,
                });
            }
            vehicle_bucket = Some(b);
        }
        if let Some((rate, burst)) = self.config.server_compact {
            let mut server = self.server_budget.lock().unwrap_or_else(|e| e.into_inner());
            let b = server.get_or_insert(Bucket::full(burst, now));
            if let Some(retry_after_ms) = b.shortfall_ms(units, rate, burst, now) {
                return Err(ServerError::ServerCompactBudget {
                    cost,
                    rate,
                    retry_after_ms,
                });
            }
            b.tokens -= units;
        }
        if let Some(b) = vehicle_bucket {
            b.tokens -= units;
        }
        Ok(())
    }

    /// Admits one upload of `vehicle` to map `map_id` at `pose`, timestamp `timestamp_ns`, or
    /// says why not (nothing is recorded for a refused upload).
    pub fn admit(&self, map_id: i64, vehicle: &str, timestamp_ns: i64, pose: &Pose2) -> Result<()> {
        if self.config.rate.is_none() && self.config.max_speed_mps.is_none() {
            return Ok(());
        }
        let now = Instant::now();
        let mut vehicles = self.vehicles.lock().unwrap_or_else(|e| e.into_inner());
        if vehicles.len() >= MAX_VEHICLES {
            vehicles.clear();
        }
        let burst = self.config.rate.map_or(0.0, |(_, b)| b);
        let v = vehicles
            .entry((map_id, vehicle.to_owned()))
            .or_insert(Vehicle {
                uploads: Bucket::full(burst, now),
                last: None,
            });
        if let Some((rate, burst)) = self.config.rate {
            v.uploads.refill(rate, burst, now);
            if v.uploads.tokens < 1.0 {
                return Err(ServerError::VehicleRateLimited {
                    vehicle: vehicle.to_owned(),
                    rate,
                    retry_after_ms: v.uploads.wait_ms(1.0, rate),
                });
            }
        }
        if let (Some(max), Some((t0, x0, y0))) = (self.config.max_speed_mps, v.last) {
            let dt_s = (timestamp_ns - t0) as f64 * 1e-9;
            let moved_m = (pose.x_m - x0).hypot(pose.y_m - y0);
            if moved_m > max * dt_s.abs() + POSE_SLACK_M {
                return Err(ServerError::Implausible(format!(
                    "vehicle '{vehicle}' moved {moved_m:.1} m in {dt_s:.3} s since its previous \
                     upload (at most {max} m/s plus {POSE_SLACK_M} m)"
                )));
            }
        }
        if self.config.rate.is_some() {
            v.uploads.tokens -= 1.0;
        }
        if v.last.is_none_or(|(t0, _, _)| timestamp_ns >= t0) {
            v.last = Some((timestamp_ns, pose.x_m, pose.y_m));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_passes_then_the_rate_holds() {
        let l = VehicleLimits::new(LimitConfig {
            rate: Some((10.0, 3.0)),
            ..LimitConfig::default()
        });
        let p = Pose2::new(0.0, 0.0, 0.0).unwrap();
        for n in 0..3 {
            l.admit(1, "a", n, &p).unwrap();
        }
        let e = l.admit(1, "a", 4, &p).unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        // Another vehicle has its own bucket.
        l.admit(1, "b", 0, &p).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(120));
        l.admit(1, "a", 5, &p).unwrap();
    }

    #[test]
    fn a_jump_faster_than_a_car_is_refused() {
        let l = VehicleLimits::new(LimitConfig {
            max_speed_mps: Some(70.0),
            ..LimitConfig::default()
        });
        let at = |x: f64| Pose2::new(x, 0.0, 0.0).unwrap();
        l.admit(1, "a", 0, &at(0.0)).unwrap();
        // 1 s later, 60 m on: fine; 1 s later still, 200 m on: no car does that.
        l.admit(1, "a", 1_000_000_000, &at(60.0)).unwrap();
        let e = l.admit(1, "a", 2_000_000_000, &at(260.0)).unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e}");
        assert!(e.to_string().contains("moved 200.0 m"), "{e}");
        // The refused pose was not recorded: the next plausible one passes.
        l.admit(1, "a", 2_000_000_000, &at(120.0)).unwrap();
    }

    #[test]
    fn compact_work_is_charged_against_a_budget() {
        let l = VehicleLimits::new(LimitConfig {
            compact: Some((1000.0, 5000.0)),
            ..LimitConfig::default()
        });
        l.charge_compact(1, "a", 4000).unwrap();
        let e = l.charge_compact(1, "a", 4000).unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.to_string().contains("4000 cost units"), "{e}");
        // Nothing was charged for the refusal: 1,000 left plus the refill covers 1,000 now.
        l.charge_compact(1, "a", 1000).unwrap();
        // Another vehicle, and the same vehicle on another map, have their own budgets.
        l.charge_compact(1, "b", 5000).unwrap();
        l.charge_compact(2, "a", 5000).unwrap();
        // No budget configured: anything passes.
        let off = VehicleLimits::new(LimitConfig::default());
        off.charge_compact(1, "a", u64::MAX).unwrap();
    }

    #[test]
    fn the_server_wide_budget_bounds_callers_under_new_ids_and_charges_both_or_neither() {
        let l = VehicleLimits::new(LimitConfig {
            compact: Some((1000.0, 5000.0)),
            server_compact: Some((1000.0, 12_000.0)),
            ..LimitConfig::default()
        });
        // Each new vehicle id has a full budget of its own, but they share the server's.
        l.charge_compact(1, "n1", 5000).unwrap();
        l.charge_compact(1, "n2", 5000).unwrap();
        let e = l.charge_compact(1, "n3", 5000).unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.to_string().contains("all vehicles together"), "{e}");
        let status = tonic::Status::from(e);
        assert!(
            status
                .metadata()
                .get(hrmap_proto::RETRY_AFTER_MS_KEY)
                .is_some(),
            "{status:?}"
        );
        // The refusal charged n3 nothing: its whole budget is there once the server's is.
        l.charge_compact(1, "n3", 2000).unwrap();
        let e = l.charge_compact(1, "n3", 3000).unwrap_err();
        assert!(e.to_string().contains("all vehicles together"), "{e}");
        // A vehicle over its own budget is refused for that, charging the server nothing.
        let e = l.charge_compact(1, "n1", 100).unwrap_err();
        assert!(e.to_string().contains("vehicle 'n1'"), "{e}");
        // Either refusal is answered after its wait, within 10 to 250 ms.
        let delay = refusal_delay(&e);
        assert!((10..=250).contains(&delay.as_millis()), "{delay:?}");
        let long = ServerError::ServerCompactBudget {
            cost: 1,
            rate: 1.0,
            retry_after_ms: 60_000,
        };
        assert_eq!(refusal_delay(&long).as_millis(), 250);
    }
}
