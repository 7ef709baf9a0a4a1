//! End-to-end upload benchmark: a real server (in-process, real SQLite file with WAL and
//! `synchronous = FULL`) on loopback gRPC, 64 concurrent uploaders each waiting for its durable
//! acknowledgement before the next upload. Reports uploads/s and p50/p99 latency.
//!
//! Run: `cargo bench -p hrmap-server --bench ingest` (`BENCH_SECS`, `BENCH_UPLOADERS`,
//! `BENCH_CONNECTIONS`, `BENCH_MERGE_WORKERS` tune it).
//! The load generator shares the machine's cores with the server.

use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_client::connection::{Bytes, UploadRequest};
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2};
use tokio::sync::Mutex;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// A sparse raster like a real one: a few lines of elements (about 4% of the pixels).
fn raster(seed: u64) -> LocalRaster {
    let mut r = LocalRaster::zeros();
    for k in 0..3 {
        for line in 0..3u64 {
            let c = ((seed * 7 + line * 31 + k as u64 * 13) % 100) as usize;
            for row in 0..200 {
                for dc in 0..3 {
                    r.set(k, row, (c + dc) % 100, 1);
                }
            }
        }
    }
    r
}

fn main() {
    let secs: f64 = env_or("BENCH_SECS", 10.0);
    let uploaders: usize = env_or("BENCH_UPLOADERS", 64);
    let connections: usize = env_or("BENCH_CONNECTIONS", 8);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async move {
        let dir = tempfile::tempdir().unwrap();
        let db = format!("sqlite://{}", dir.path().join("bench.db").display());
        let mut config = hrmap_server::Config::new(db);
        config.merge_workers = env_or("BENCH_MERGE_WORKERS", 0);
        let server = hrmap_server::spawn(config).await.unwrap();
        let (url, http_addr) = (server.url(), server.http);
        let mut conns = Vec::new();
        for _ in 0..connections {
            conns.push(MapConnection::builder(&url).connect().await.unwrap());
        }
        conns[0].admin().create_map("bench", &Policy::paper()).await.unwrap();
        let rasters: Vec<LocalRaster> = (0..32).map(raster).collect();
        // Each distinct raster is packed and compressed once, as a vehicle does for each frame;
        // the load generator then only sends (it shares the server's two cores).
        let payloads: Arc<Vec<Bytes>> = Arc::new(
            rasters
                .iter()
                .map(|r| hrmap_core::compress(&r.to_packed(), 1).into())
                .collect(),
        );
        let latencies = Arc::new(Mutex::new(Vec::<f64>::new()));
        let start = Instant::now();
        let deadline = start + Duration::from_secs_f64(secs);
        let mut tasks = Vec::new();
        for v in 0..uploaders {
            let mut conn = conns[v % connections].clone();
            let (payloads, latencies) = (payloads.clone(), latencies.clone());
            tasks.push(tokio::spawn(async move {
                let mut mine = Vec::new();
                let mut n = 0u64;
                // Each vehicle drives its own road across a 3 km x 3 km city.
                let (x0, y0) = ((v % 8) as f64 * 375.0 - 1500.0, (v / 8) as f64 * 375.0 - 1500.0);
                while Instant::now() < deadline {
                    let id = format!("v{v}-{n}");
                    let pose = Pose2::new(x0 + (n % 200) as f64 * 1.5, y0, (0.3 + v as f64) % std::f64::consts::TAU).unwrap();
                    let up = UploadRequest {
                        map: "bench".into(),
                        vehicle_id: "bench".into(),
                        upload_id: id,
                        timestamp_ns: n as i64,
                        pose,
                        raster: payloads[(n as usize + v) % payloads.len()].clone(),
                        zstd: true,
                        compact: false,
                    };
                    let t = Instant::now();
                    conn.send_upload(up).await.expect("upload");
                    mine.push(t.elapsed().as_secs_f64());
                    n += 1;
                }
                latencies.lock().await.extend(mine);
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        let elapsed = start.elapsed().as_secs_f64();
        let mut lat = latencies.lock().await.clone();
        lat.sort_by(f64::total_cmp);
        let pct = |p: f64| lat[((lat.len() as f64 * p) as usize).min(lat.len() - 1)] * 1e3;
        println!(
            "ingest: {uploaders} uploaders over {connections} connections, {} uploads in {elapsed:.1} s: \
             {:.0} uploads/s, latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            lat.len(),
            lat.len() as f64 / elapsed,
            pct(0.50),
            pct(0.99),
            lat.last().unwrap() * 1e3
        );
        print_server_stats(http_addr).await;
        let wal = dir.path().join("bench.db-wal");
        let size = |p: &std::path::Path| std::fs::metadata(p).map_or(0, |m| m.len()) / (1 << 20);
        println!(
            "database {} MiB, WAL {} MiB",
            size(&dir.path().join("bench.db")),
            size(&wal)
        );
        server.stop().await.unwrap();
    });
}

/// Where the server's time went, from its own /metrics: mean group-commit time, batch size and
/// batch merge time.
async fn print_server_stats(addr: std::net::SocketAddr) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).await.unwrap();
    let value = |name: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(name).and_then(|v| v.trim().parse().ok()))
            .unwrap_or(f64::NAN)
    };
    let mean = |h: &str| value(&format!("{h}_sum ")) / value(&format!("{h}_count "));
    println!(
        "server: {:.0} group commits, mean {:.1} uploads each, commit {:.2} ms, merge {:.2} ms per batch",
        value("hrmap_commit_seconds_count "),
        mean("hrmap_commit_batch_uploads"),
        mean("hrmap_commit_seconds") * 1e3,
        mean("hrmap_merge_batch_seconds") * 1e3,
    );
}
