//! An idle server is idle whatever the number of maps: with 10,000 maps (a few of them written
//! to once), a real `hrmap-server` process uses next to no CPU and writes nothing to disk once
//! the one checkpoint of the changed tiles is done. Measured from /proc (Linux).

use std::time::Duration;

use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{Policy, Pose2};
use hrmap_e2e::{random_raster, ServerProcess};

const MAPS: usize = 10_000;

/// `(CPU seconds used, bytes written to storage)` of a process so far.
fn usage(pid: u32) -> (f64, u64) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("/proc/PID/stat");
    // Fields after the command name (which is in parentheses): utime is the 14th field overall.
    let rest = &stat[stat.rfind(')').expect("stat format") + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    let hz = 100.0; // USER_HZ on Linux
    let io = std::fs::read_to_string(format!("/proc/{pid}/io")).expect("/proc/PID/io");
    let written = io
        .lines()
        .find_map(|l| l.strip_prefix("write_bytes: "))
        .and_then(|v| v.trim().parse().ok())
        .expect("write_bytes in /proc/PID/io");
    (ticks / hz, written)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_server_with_10000_maps_is_idle() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("many.db");
    let server = ServerProcess::start(
        &db,
        &[
            "--checkpoint-interval-ms",
            "200",
            "--checkpoint-uploads",
            "1",
        ],
    );
    let url = server.url();
    let mut creators = Vec::new();
    for c in 0..8 {
        let url = url.clone();
        creators.push(tokio::spawn(async move {
            let mut conn = MapConnection::builder(&url).connect().await.unwrap();
            for n in (c..MAPS).step_by(8) {
                conn.admin()
                    .create_map(&format!("map{n:05}"), &Policy::paper())
                    .await
                    .unwrap();
            }
        }));
    }
    for c in creators {
        c.await.unwrap();
    }
    let mut conn = MapConnection::builder(&url).connect().await.unwrap();
    assert_eq!(conn.list_maps().await.unwrap().len(), MAPS);
    // A few maps change once: their tiles are checkpointed once, then nothing is left to do.
    for n in 0..20 {
        let raster = random_raster(n, 100);
        let id = format!("u{n}");
        let map = format!("map{:05}", n * 499);
        let up = Upload {
            map: &map,
            vehicle_id: "veh",
            upload_id: &id,
            timestamp_ns: 1,
            pose: Pose2::new(0.0, 0.0, 0.0).unwrap(),
            raster: &raster,
        };
        conn.upload(&up, true).await.unwrap();
    }
    drop(conn);
    tokio::time::sleep(Duration::from_secs(2)).await;

    let pid = server.pid();
    let (cpu0, written0) = usage(pid);
    let window = Duration::from_secs(5);
    tokio::time::sleep(window).await;
    let (cpu1, written1) = usage(pid);
    let cpu_share = (cpu1 - cpu0) / window.as_secs_f64();
    let written = written1 - written0;
    eprintln!(
        "idle with {MAPS} maps: {:.2} % of a core, {written} bytes written in {window:?}",
        cpu_share * 100.0
    );
    assert!(
        cpu_share < 0.02,
        "{:.1} % of a core while idle",
        cpu_share * 100.0
    );
    assert_eq!(written, 0, "bytes written while idle");
    server.terminate();
}

/// A single server's checkpoint waits for `--checkpoint-uploads` uploads (or
/// `--checkpoint-max-interval-ms`): fewer uploads are not checkpointed however many intervals
/// pass, the one that reaches the count is, within an interval or two.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn checkpoints_wait_for_enough_uploads() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("spaced.db");
    let args = [
        "--checkpoint-interval-ms",
        "100",
        "--checkpoint-uploads",
        "20",
        "--checkpoint-max-interval-ms",
        "600000",
    ];
    let server = ServerProcess::start(&db, &args);
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "spaced", &Policy::paper()).await;
    // Past the first check (which writes a checkpoint whatever the count).
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Upload n, 40 m from the last: each dirties tiles of its own.
    let mut upload = async |n: usize| {
        let raster = random_raster(n as u64, 100);
        let id = format!("u{n}");
        let up = Upload {
            map: "spaced",
            vehicle_id: "veh",
            upload_id: &id,
            timestamp_ns: 1,
            pose: Pose2::new(40.0 * n as f64, 0.0, 0.0).unwrap(),
            raster: &raster,
        };
        conn.upload(&up, true).await.unwrap();
    };
    for n in 0..19 {
        upload(n).await;
    }
    // Ten intervals with 19 uploads merged: nothing written.
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(server.metric("hrmap_tiles_checkpointed_total"), 0.0);
    upload(19).await;
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while server.metric("hrmap_tiles_checkpointed_total") == 0.0 {
        assert!(
            std::time::Instant::now() < deadline,
            "the 20th upload brought no checkpoint in 5 s"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server.terminate();
}
