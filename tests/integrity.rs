//! Garbage written into the middle of a real database file: `hrmap-server` refuses to start
//! (SQLite's `quick_check` before serving) with a clear error and a non-zero exit, instead of
//! saying ready and taking uploads on a damaged file.

use std::io::{Seek, SeekFrom, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hrmap_client::upload::Upload;
use hrmap_core::{Policy, Pose2};
use hrmap_e2e::{bin_path, random_raster, ServerProcess};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_with_garbage_in_the_middle_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("damaged.db");
    let server = ServerProcess::start(&db, &[]);
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "m", &Policy::paper()).await;
    for n in 0..300 {
        let raster = random_raster(n, 400);
        let id = format!("u{n}");
        let up = Upload {
            map: "m",
            vehicle_id: "veh",
            upload_id: &id,
            timestamp_ns: 1,
            pose: Pose2::new(n as f64 * 9.0, 0.0, 0.0).unwrap(),
            raster: &raster,
        };
        conn.upload(&up, false).await.unwrap();
    }
    drop(conn);
    // A clean stop folds the write-ahead log into the file.
    server.terminate();
    let len = std::fs::metadata(&db).unwrap().len();
    assert!(len > 1 << 20, "database of {len} bytes");

    let mut f = std::fs::OpenOptions::new().write(true).open(&db).unwrap();
    f.seek(SeekFrom::Start(len / 2)).unwrap();
    let garbage: Vec<u8> = (0..16 * 1024u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    f.write_all(&garbage).unwrap();
    f.sync_all().unwrap();
    drop(f);

    let mut child = Command::new(bin_path("hrmap-server"))
        .arg("serve")
        .arg("--db")
        .arg(format!("sqlite://{}", db.display()))
        .args(["--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the server kept running on a damaged file"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!status.success());
    assert!(!stdout.contains("ready"), "it said ready: {stdout}");
    assert!(
        stderr.contains("fails its integrity check") && stderr.contains("quick_check"),
        "{stderr}"
    );
}
