//! Prometheus metrics: counters and histograms on atomics, rendered as text exposition.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::listener::ConnStats;

/// A histogram with fixed bucket bounds (seconds or counts).
pub struct Histogram {
    bounds: &'static [f64],
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_bits: AtomicU64,
}

impl Histogram {
    fn new(bounds: &'static [f64]) -> Self {
        Self {
            bounds,
            buckets: bounds.iter().map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_bits: AtomicU64::new(0f64.to_bits()),
        }
    }

    /// Records one observation.
    pub fn observe(&self, v: f64) {
        if let Some(n) = self.bounds.iter().position(|&b| v <= b) {
            self.buckets[n].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        let _ = self
            .sum_bits
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |bits| {
                Some((f64::from_bits(bits) + v).to_bits())
            });
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cumulative = 0;
        for (b, n) in self.bounds.iter().zip(&self.buckets) {
            cumulative += n.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cumulative}");
        }
        let count = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let sum = f64::from_bits(self.sum_bits.load(Ordering::Relaxed));
        let _ = writeln!(out, "{name}_sum {sum}\n{name}_count {count}");
    }
}

const LATENCY_S: &[f64] = &[
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
];
const BATCH: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0];

/// All metrics of the server.
pub struct Metrics {
    /// Uploads merged.
    pub uploads_accepted: AtomicU64,
    /// Uploads acknowledged as duplicates.
    pub uploads_duplicate: AtomicU64,
    /// Uploads rejected (bad input or storage failure).
    pub uploads_rejected: AtomicU64,
    /// Failed requests by gRPC code (index = code).
    pub errors: [AtomicU64; 17],
    /// Receive-to-acknowledgement latency of uploads.
    pub upload_latency: Histogram,
    /// Time to merge one committed batch into the tiles.
    pub merge_batch: Histogram,
    /// Time of one group commit (transaction and fsync).
    pub commit: Histogram,
    /// Uploads per group commit.
    pub commit_batch_size: Histogram,
    /// Tiles written by checkpoints.
    pub tiles_checkpointed: AtomicU64,
    /// Connections of the gRPC listener.
    pub grpc_connections: Arc<ConnStats>,
    /// Connections of the HTTP listener.
    pub http_connections: Arc<ConnStats>,
}

/// The store's state, read when the metrics are rendered.
#[derive(Debug, Clone, Copy, Default)]
pub struct StoreGauges {
    /// Bytes free on the database's file system (None: not a file, or unknown).
    pub disk_free_bytes: Option<u64>,
    /// The reserve below which uploads are refused.
    pub disk_reserve_bytes: u64,
    /// Whether the last write transaction failed.
    pub failing: bool,
    /// Write transactions failed since start.
    pub write_failures: u64,
    /// Maps quarantined at start.
    pub quarantined_maps: usize,
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            uploads_accepted: AtomicU64::new(0),
            uploads_duplicate: AtomicU64::new(0),
            uploads_rejected: AtomicU64::new(0),
            errors: std::array::from_fn(|_| AtomicU64::new(0)),
            upload_latency: Histogram::new(LATENCY_S),
            merge_batch: Histogram::new(LATENCY_S),
            commit: Histogram::new(LATENCY_S),
            commit_batch_size: Histogram::new(BATCH),
            tiles_checkpointed: AtomicU64::new(0),
            grpc_connections: Arc::default(),
            http_connections: Arc::default(),
        }
    }
}

impl Metrics {
    /// Counts a failed request.
    pub fn error(&self, code: tonic::Code) {
        let n = (code as usize).min(16);
        self.errors[n].fetch_add(1, Ordering::Relaxed);
    }

    /// The text exposition; `maps` is `(name, tiles, uploads)` per map.
    pub fn render(&self, maps: &[(String, usize, u64)], store: &StoreGauges) -> String {
        let mut out = String::new();
        let counter = |out: &mut String, name: &str, help: &str, v: u64| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
            );
        };
        let _ = writeln!(
            out,
            "# HELP hrmap_uploads_total Uploads by result.\n# TYPE hrmap_uploads_total counter"
        );
        for (result, c) in [
            ("accepted", &self.uploads_accepted),
            ("duplicate", &self.uploads_duplicate),
            ("rejected", &self.uploads_rejected),
        ] {
            let _ = writeln!(
                out,
                "hrmap_uploads_total{{result=\"{result}\"}} {}",
                c.load(Ordering::Relaxed)
            );
        }
        let _ = writeln!(
            out,
            "# HELP hrmap_grpc_errors_total Failed gRPC requests by status code.\n# TYPE hrmap_grpc_errors_total counter"
        );
        for (code, c) in self.errors.iter().enumerate() {
            let v = c.load(Ordering::Relaxed);
            if v > 0 {
                let _ = writeln!(
                    out,
                    "hrmap_grpc_errors_total{{code=\"{:?}\"}} {v}",
                    tonic::Code::from(code as i32)
                );
            }
        }
        counter(
            &mut out,
            "hrmap_tiles_checkpointed_total",
            "Tiles written to the database by checkpoints.",
            self.tiles_checkpointed.load(Ordering::Relaxed),
        );
        let _ = writeln!(
            out,
            "# HELP hrmap_tiles Tiles held per map.\n# TYPE hrmap_tiles gauge"
        );
        for (name, tiles, _) in maps {
            let _ = writeln!(out, "hrmap_tiles{{map=\"{name}\"}} {tiles}");
        }
        let _ = writeln!(
            out,
            "# HELP hrmap_map_uploads Uploads applied per map.\n# TYPE hrmap_map_uploads gauge"
        );
        for (name, _, uploads) in maps {
            let _ = writeln!(out, "hrmap_map_uploads{{map=\"{name}\"}} {uploads}");
        }
        let gauge = |out: &mut String, name: &str, help: &str, v: u64| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        };
        if let Some(free) = store.disk_free_bytes {
            gauge(
                &mut out,
                "hrmap_disk_free_bytes",
                "Bytes free on the database's file system.",
                free,
            );
        }
        gauge(
            &mut out,
            "hrmap_disk_reserve_bytes",
            "Uploads are refused while fewer bytes than this are free (--disk-reserve-mb).",
            store.disk_reserve_bytes,
        );
        gauge(
            &mut out,
            "hrmap_store_failing",
            "1 while the store's last write transaction failed (readyz is 503).",
            u64::from(store.failing),
        );
        counter(
            &mut out,
            "hrmap_store_write_failures_total",
            "Write transactions that failed (rolled back, connection discarded).",
            store.write_failures,
        );
        gauge(
            &mut out,
            "hrmap_maps_quarantined",
            "Maps whose stored rows did not decode at start (served as unavailable).",
            store.quarantined_maps as u64,
        );
        let _ = writeln!(
            out,
            "# HELP hrmap_connections Connections open per listener.\n# TYPE hrmap_connections gauge"
        );
        let listeners = [
            ("grpc", &self.grpc_connections),
            ("http", &self.http_connections),
        ];
        for (listener, c) in listeners {
            let _ = writeln!(
                out,
                "hrmap_connections{{listener=\"{listener}\"}} {}",
                c.open.load(Ordering::Relaxed)
            );
        }
        let _ = writeln!(
            out,
            "# HELP hrmap_connections_closed_total Connections the server closed, by listener and reason.\n# TYPE hrmap_connections_closed_total counter"
        );
        for (listener, c) in listeners {
            for (reason, v) in [
                ("refused", &c.refused),
                ("handshake_timeout", &c.handshake_timeouts),
                ("idle", &c.idle_closed),
                ("drain_timeout", &c.drain_closed),
            ] {
                let _ = writeln!(
                    out,
                    "hrmap_connections_closed_total{{listener=\"{listener}\",reason=\"{reason}\"}} {}",
                    v.load(Ordering::Relaxed)
                );
            }
        }
        self.upload_latency.render(
            &mut out,
            "hrmap_upload_latency_seconds",
            "Upload receive-to-acknowledgement latency (durable and merged).",
        );
        self.merge_batch.render(
            &mut out,
            "hrmap_merge_batch_seconds",
            "Time to merge one committed batch into the tiles.",
        );
        self.commit.render(
            &mut out,
            "hrmap_commit_seconds",
            "Time of one group commit (transaction and fsync).",
        );
        self.commit_batch_size.render(
            &mut out,
            "hrmap_commit_batch_uploads",
            "Uploads per group commit.",
        );
        out
    }
}
