//! Prometheus metrics through `prometheus-client`: counters and histograms the request paths
//! update, and values read at scrape time (per-map tiles and uploads, the store's state, the
//! listeners' connections) encoded by a collector. `/metrics` serves OpenMetrics text.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use crate::listener::ConnStats;

/// The content type of `/metrics`.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

const LATENCY_S: [f64; 14] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
];
const BATCH: [f64; 10] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0];

/// What became of an upload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UploadResult {
    /// Stored and merged.
    Accepted,
    /// A repeated id, answered with the original.
    Duplicate,
    /// Refused (bad input, a conflicting repeat, a storage failure).
    Rejected,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct ResultLabel {
    result: &'static str,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct CodeLabel {
    code: String,
}

/// All metrics of the server.
pub struct Metrics {
    registry: Registry,
    uploads: Family<ResultLabel, Counter>,
    errors: Family<CodeLabel, Counter>,
    /// Receive-to-acknowledgement latency of uploads, seconds.
    pub upload_latency: Histogram,
    /// Time to merge one committed batch into the tiles, seconds.
    pub merge_batch: Histogram,
    /// Time of one group commit (transaction and fsync), seconds.
    pub commit: Histogram,
    /// Uploads per group commit.
    pub commit_batch_size: Histogram,
    /// Tiles written by checkpoints.
    pub tiles_checkpointed: Counter,
    /// Cost units of the compact updates charged to the budgets (DESIGN.md "What a compact
    /// update may cost").
    pub compact_cost_units: Counter,
    /// Tiles dropped from memory under the tile bound.
    pub tiles_evicted: Counter,
    /// Uploads refused by the plausibility check (`--max-speed-mps`).
    pub implausible: Counter,
    /// Cluster: the node's share of the work and its failures.
    pub cluster: ClusterMetrics,
    /// Connections of the gRPC listener.
    pub grpc_connections: Arc<ConnStats>,
    /// Connections of the HTTP listener.
    pub http_connections: Arc<ConnStats>,
    scrape: Arc<ScrapeValues>,
}

/// A cluster node's metrics (all 0 on a single node).
#[derive(Debug, Clone)]
pub struct ClusterMetrics {
    /// Lease buckets held ready (merged by this node).
    pub buckets_held: Gauge,
    /// Every upload up to this sequence number is applied to the buckets held.
    pub applied_seq: Gauge,
    /// Uploads in the log past `applied_seq` at the last poll.
    pub lag_seq: Gauge,
    /// Buckets taken (each a new epoch: tiles loaded, log replayed).
    pub buckets_acquired: Counter,
    /// Buckets given up: released to a joining node, or lost (lease expired, fenced).
    pub buckets_dropped: Counter,
    /// Checkpoint writes of a bucket refused because its lease was no longer this node's.
    pub fenced_writes: Counter,
    /// Log rows read by the tail and applied (to at least one tile held).
    pub uploads_applied: Counter,
    /// Commit-to-acknowledgement wait for the owners to apply an upload, seconds.
    pub ack_wait: Histogram,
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

/// One map's gauges.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapGauges {
    /// The map's name.
    pub name: String,
    /// Tiles of the map, in memory and only in the store.
    pub tiles: usize,
    /// Tiles in memory.
    pub tiles_in_memory: usize,
    /// Uploads applied.
    pub uploads: u64,
}

/// Values read at scrape time: the maps' gauges and the store's state, set by
/// [`Metrics::render`] just before encoding, and the listeners' connection counters.
#[derive(Debug, Default)]
struct ScrapeValues {
    now: Mutex<(Vec<MapGauges>, StoreGauges)>,
    grpc: Arc<ConnStats>,
    http: Arc<ConnStats>,
}

fn histogram(bounds: &[f64]) -> Histogram {
    Histogram::new(bounds.iter().copied())
}

impl Default for Metrics {
    fn default() -> Self {
        let grpc_connections = Arc::<ConnStats>::default();
        let http_connections = Arc::<ConnStats>::default();
        let scrape = Arc::new(ScrapeValues {
            now: Mutex::default(),
            grpc: grpc_connections.clone(),
            http: http_connections.clone(),
        });
        let mut m = Self {
            registry: Registry::default(),
            uploads: Family::default(),
            errors: Family::default(),
            upload_latency: histogram(&LATENCY_S),
            merge_batch: histogram(&LATENCY_S),
            commit: histogram(&LATENCY_S),
            commit_batch_size: histogram(&BATCH),
            tiles_checkpointed: Counter::default(),
            compact_cost_units: Counter::default(),
            tiles_evicted: Counter::default(),
            implausible: Counter::default(),
            cluster: ClusterMetrics {
                buckets_held: Gauge::default(),
                applied_seq: Gauge::default(),
                lag_seq: Gauge::default(),
                buckets_acquired: Counter::default(),
                buckets_dropped: Counter::default(),
                fenced_writes: Counter::default(),
                uploads_applied: Counter::default(),
                ack_wait: histogram(&LATENCY_S),
            },
            grpc_connections,
            http_connections,
            scrape,
        };
        let r = &mut m.registry;
        // Counter names get their `_total` suffix from the encoder.
        r.register("hrmap_uploads", "Uploads by result.", m.uploads.clone());
        r.register(
            "hrmap_grpc_errors",
            "Failed gRPC requests by status code.",
            m.errors.clone(),
        );
        r.register(
            "hrmap_tiles_checkpointed",
            "Tiles written to the database by checkpoints.",
            m.tiles_checkpointed.clone(),
        );
        r.register(
            "hrmap_compact_cost_units",
            "Cost units of the compact updates charged to the vehicles' and the server's budgets.",
            m.compact_cost_units.clone(),
        );
        r.register(
            "hrmap_tiles_evicted",
            "Tiles dropped from memory under --tile-memory-mb (written first when changed).",
            m.tiles_evicted.clone(),
        );
        r.register(
            "hrmap_upload_latency_seconds",
            "Upload receive-to-acknowledgement latency (durable and merged).",
            m.upload_latency.clone(),
        );
        r.register(
            "hrmap_merge_batch_seconds",
            "Time to merge one committed batch into the tiles.",
            m.merge_batch.clone(),
        );
        r.register(
            "hrmap_commit_seconds",
            "Time of one group commit (transaction and fsync).",
            m.commit.clone(),
        );
        r.register(
            "hrmap_commit_batch_uploads",
            "Uploads per group commit.",
            m.commit_batch_size.clone(),
        );
        r.register(
            "hrmap_uploads_implausible",
            "Uploads refused: the pose moved further than --max-speed-mps allows.",
            m.implausible.clone(),
        );
        let c = &m.cluster;
        r.register(
            "hrmap_cluster_buckets_held",
            "Lease buckets this node holds ready and merges (cluster).",
            c.buckets_held.clone(),
        );
        r.register(
            "hrmap_cluster_applied_seq",
            "Every upload up to this sequence number is applied to the buckets held (cluster).",
            c.applied_seq.clone(),
        );
        r.register(
            "hrmap_cluster_lag_seq",
            "Sequence numbers in the log past the applied one at the last poll (cluster).",
            c.lag_seq.clone(),
        );
        r.register(
            "hrmap_cluster_buckets_acquired",
            "Buckets taken: tiles loaded and the log replayed under a new epoch (cluster).",
            c.buckets_acquired.clone(),
        );
        r.register(
            "hrmap_cluster_buckets_dropped",
            "Buckets given up: released to another node or lost with the lease (cluster).",
            c.buckets_dropped.clone(),
        );
        r.register(
            "hrmap_cluster_fenced_writes",
            "Checkpoint writes refused because the bucket's lease was no longer held (cluster).",
            c.fenced_writes.clone(),
        );
        r.register(
            "hrmap_cluster_uploads_applied",
            "Log rows applied by this node to the tiles it holds (cluster).",
            c.uploads_applied.clone(),
        );
        r.register(
            "hrmap_cluster_ack_wait_seconds",
            "Commit-to-acknowledgement wait for the owners to apply an upload (cluster).",
            c.ack_wait.clone(),
        );
        r.register_collector(Box::new(m.scrape.clone()));
        // Every upload result is exported from the start, at 0 (a rate needs the series).
        for result in ["accepted", "duplicate", "rejected"] {
            let _created = m.uploads.get_or_create(&ResultLabel { result });
        }
        m
    }
}

impl Metrics {
    /// Counts a failed request.
    pub fn error(&self, code: tonic::Code) {
        self.errors
            .get_or_create(&CodeLabel {
                code: format!("{code:?}"),
            })
            .inc();
    }

    /// Counts an upload's result.
    pub fn upload(&self, result: UploadResult) {
        let result = match result {
            UploadResult::Accepted => "accepted",
            UploadResult::Duplicate => "duplicate",
            UploadResult::Rejected => "rejected",
        };
        self.uploads.get_or_create(&ResultLabel { result }).inc();
    }

    /// The OpenMetrics text.
    pub fn render(&self, maps: Vec<MapGauges>, store: StoreGauges) -> String {
        // Scrapes are serialized by the lock, so the values encoded are the ones set here.
        let mut now = self.scrape.now.lock().unwrap_or_else(|e| e.into_inner());
        *now = (maps, store);
        drop(now);
        let mut out = String::new();
        // Encoding into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

fn gauge(
    encoder: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    value: u64,
) -> Result<(), std::fmt::Error> {
    let g = ConstGauge::new(value);
    g.encode(encoder.encode_descriptor(name, help, None, g.metric_type())?)
}

/// User plus system CPU time of this process, seconds, from `/proc/self/stat` (Linux; in
/// clock ticks of `USER_HZ`, 100 a second on every Linux architecture's user ABI); `None`
/// elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold anything: count from after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace().skip(11);
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / 100.0)
}

impl Collector for ScrapeValues {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let (maps, store) = self
            .now
            .lock()
            .map(|g| g.clone())
            .unwrap_or_else(|e| e.into_inner().clone());
        for (name, help, pick) in [
            (
                "hrmap_tiles",
                "Tiles per map (in memory and only in the store).",
                (|m: &MapGauges| m.tiles as u64) as fn(&_) -> u64,
            ),
            (
                "hrmap_tiles_in_memory",
                "Decoded tiles held in memory per map.",
                |m| m.tiles_in_memory as u64,
            ),
            ("hrmap_map_uploads", "Uploads applied per map.", |m| {
                m.uploads
            }),
        ] {
            let mut family = encoder.encode_descriptor(
                name,
                help,
                None,
                prometheus_client::metrics::MetricType::Gauge,
            )?;
            for m in &maps {
                let labels = [("map", m.name.as_str())];
                ConstGauge::new(pick(m)).encode(family.encode_family(&labels)?)?;
            }
        }
        if let Some(free) = store.disk_free_bytes {
            gauge(
                &mut encoder,
                "hrmap_disk_free_bytes",
                "Bytes free on the database's file system.",
                free,
            )?;
        }
        gauge(
            &mut encoder,
            "hrmap_disk_reserve_bytes",
            "Uploads are refused while fewer bytes than this are free (--disk-reserve-mb).",
            store.disk_reserve_bytes,
        )?;
        gauge(
            &mut encoder,
            "hrmap_store_failing",
            "1 while the store's last write transaction failed (readyz is 503).",
            u64::from(store.failing),
        )?;
        let failures = ConstCounter::new(store.write_failures);
        failures.encode(encoder.encode_descriptor(
            "hrmap_store_write_failures",
            "Write transactions that failed (rolled back, connection discarded).",
            None,
            failures.metric_type(),
        )?)?;
        gauge(
            &mut encoder,
            "hrmap_maps_quarantined",
            "Maps whose stored rows did not decode at start (served as unavailable).",
            store.quarantined_maps as u64,
        )?;
        if let Some(cpu_s) = process_cpu_seconds() {
            let cpu = ConstCounter::new(cpu_s);
            cpu.encode(encoder.encode_descriptor(
                "process_cpu_seconds",
                "User and system CPU time of the server process, seconds (what a load test \
                 divides by the work it sent).",
                None,
                cpu.metric_type(),
            )?)?;
        }
        let listeners = [("grpc", &self.grpc), ("http", &self.http)];
        let mut open = encoder.encode_descriptor(
            "hrmap_connections",
            "Connections open per listener.",
            None,
            prometheus_client::metrics::MetricType::Gauge,
        )?;
        for (listener, c) in listeners {
            let v = c.open.load(Ordering::Relaxed) as u64;
            ConstGauge::new(v).encode(open.encode_family(&[("listener", listener)])?)?;
        }
        let mut closed = encoder.encode_descriptor(
            "hrmap_connections_closed",
            "Connections the server closed, by listener and reason.",
            None,
            prometheus_client::metrics::MetricType::Counter,
        )?;
        for (listener, c) in listeners {
            for (reason, v) in [
                ("refused", &c.refused),
                ("handshake_timeout", &c.handshake_timeouts),
                ("idle", &c.idle_closed),
                ("drain_timeout", &c.drain_closed),
                ("tls_handshake_failed", &c.tls_failures),
            ] {
                let labels = [("listener", listener), ("reason", reason)];
                ConstCounter::new(v.load(Ordering::Relaxed))
                    .encode(closed.encode_family(&labels)?)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_process_cpu_time_grows_with_work() {
        let before = process_cpu_seconds().expect("/proc/self/stat");
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(300) {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
        }
        let after = process_cpu_seconds().unwrap();
        assert!(after - before >= 0.1, "{before} -> {after}");
    }

    #[test]
    fn the_exposition_keeps_the_metric_names() {
        let m = Metrics::default();
        m.upload(UploadResult::Accepted);
        m.upload(UploadResult::Accepted);
        m.upload(UploadResult::Duplicate);
        m.error(tonic::Code::InvalidArgument);
        m.upload_latency.observe(0.003);
        m.tiles_checkpointed.inc_by(4);
        m.grpc_connections.refused.fetch_add(2, Ordering::Relaxed);
        let store = StoreGauges {
            disk_free_bytes: Some(1 << 30),
            disk_reserve_bytes: 1 << 20,
            failing: true,
            write_failures: 3,
            quarantined_maps: 1,
        };
        let city = MapGauges {
            name: "city".into(),
            tiles: 12,
            tiles_in_memory: 10,
            uploads: 345,
        };
        let text = m.render(vec![city], store);
        for line in [
            "hrmap_uploads_total{result=\"accepted\"} 2",
            "hrmap_uploads_total{result=\"duplicate\"} 1",
            "hrmap_uploads_total{result=\"rejected\"} 0",
            "hrmap_grpc_errors_total{code=\"InvalidArgument\"} 1",
            "hrmap_tiles_checkpointed_total 4",
            "hrmap_upload_latency_seconds_bucket{le=\"0.005\"} 1",
            "hrmap_upload_latency_seconds_count 1",
            "hrmap_tiles{map=\"city\"} 12",
            "hrmap_tiles_in_memory{map=\"city\"} 10",
            "hrmap_map_uploads{map=\"city\"} 345",
            "hrmap_disk_free_bytes 1073741824",
            "hrmap_store_failing 1",
            "hrmap_store_write_failures_total 3",
            "hrmap_maps_quarantined 1",
            "hrmap_connections{listener=\"grpc\"} 0",
            "hrmap_connections_closed_total{listener=\"grpc\",reason=\"refused\"} 2",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "{line} missing from\n{text}"
            );
        }
        assert!(text.ends_with("# EOF\n"), "{text}");
    }
}
