//! The disk fills up under a real `hrmap-server` process whose database lies on a small tmpfs
//! (the tests mount one, as root). On the commit path and on the checkpoint path: no upload
//! that was acknowledged is lost, `/readyz` is 503 while the store cannot commit, the server
//! recovers by itself once space is back, and after `kill -9` and a restart with more space
//! the map is exactly the acknowledged uploads in their commit order.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use hrmap_client::upload::Upload;
use hrmap_client::{ClientError, MapConnection};
use hrmap_core::{LocalRaster, Policy, Pose2, TileMap};
use hrmap_e2e::{random_raster, ServerProcess, Tmpfs};

/// One upload the test sent: its content, and the seq of its acknowledgement if it got one.
struct Sent {
    id: String,
    pose: Pose2,
    raster: LocalRaster,
    acked: Option<u64>,
}

impl Sent {
    fn new(n: usize, pose: Pose2, per_mille: u64) -> Self {
        Self {
            id: format!("u{n}"),
            pose,
            raster: random_raster(n as u64 + 1, per_mille),
            acked: None,
        }
    }

    async fn send(
        &self,
        conn: &mut MapConnection,
        compress: bool,
    ) -> hrmap_client::Result<(u64, bool)> {
        let up = Upload {
            map: "full",
            vehicle_id: "veh",
            upload_id: &self.id,
            timestamp_ns: 1,
            pose: self.pose,
            raster: &self.raster,
        };
        conn.upload(&up, compress)
            .await
            .map(|a| (a.seq, a.duplicate))
    }
}

fn status_code(e: &ClientError) -> Option<tonic::Code> {
    match e {
        ClientError::Status { code, .. } => Some(*code),
        _ => None,
    }
}

/// Polls `/readyz` until it answers `status` (or panics after `within`); returns the body.
fn wait_readyz(server: &ServerProcess, status: u16, within: Duration) -> String {
    let deadline = Instant::now() + within;
    loop {
        let (got, body) = server.http_get("/readyz");
        let body = String::from_utf8_lossy(&body).to_string();
        if got == status {
            return body;
        }
        assert!(
            Instant::now() < deadline,
            "/readyz stayed {got} ({body}), expected {status}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// After a restart with room: every upload is sent again with its id. An acknowledged one must
/// come back as a duplicate with its seq; one that was refused may or may not be stored. Then
/// the map must equal every stored upload applied in seq order.
async fn check_after_restart(server: &ServerProcess, sent: &[Sent]) {
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    let mut stored = BTreeMap::new();
    for s in sent {
        let (seq, duplicate) = s.send(&mut conn, true).await.unwrap();
        if let Some(acked) = s.acked {
            assert!(duplicate, "{} was acknowledged but is not stored", s.id);
            assert_eq!(seq, acked, "{} has another seq", s.id);
        }
        stored.insert(seq, s);
    }
    assert!(!stored.is_empty());
    let mut reference = TileMap::new(Policy::paper());
    for (seq, s) in &stored {
        reference.apply_upload(&s.pose, &s.raster.pixel_masks(), *seq);
    }
    assert_eq!(
        conn.get_map("full").await.unwrap().uploads as usize,
        stored.len()
    );
    // The window of every stored upload (60 m x 30 m at any yaw fits in 240 x 240 pixels).
    let mut areas: Vec<(i64, i64)> = stored
        .values()
        .map(|s| {
            let i = (s.pose.x_m / 0.3).floor() as i64 - 120;
            let j = (s.pose.y_m / 0.3).floor() as i64 - 120;
            (i, j)
        })
        .collect();
    areas.dedup();
    for (i0, j0) in areas {
        let got = hrmap_cli::commands::region(&mut conn, "full", i0, j0, 240, 240)
            .await
            .unwrap();
        assert!(
            got == reference.region(i0, j0, 240, 240).unwrap(),
            "the map around pixel ({i0}, {j0}) differs from its uploads"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_commit_path_never_acknowledges_what_a_full_disk_did_not_store() {
    let fs = Tmpfs::mount(6);
    let db = fs.path().join("full.db");
    let args = ["--disk-reserve-mb", "0"];
    let server = ServerProcess::start(&db, &args);
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "full", &Policy::paper()).await;
    // Random rasters sent uncompressed (7,500 bytes each, they do not compress), all at one
    // place so the tiles stay few.
    let pose = |n: usize| Pose2::new(10.0 + (n % 7) as f64, -3.0, 0.1).unwrap();
    let mut sent = Vec::new();
    let mut failures = 0;
    let mut saw_503 = false;
    for n in 0..4000 {
        let mut s = Sent::new(n, pose(n), 500);
        match s.send(&mut conn, false).await {
            Ok((seq, duplicate)) => {
                assert!(!duplicate);
                s.acked = Some(seq);
            }
            Err(e) => {
                assert_eq!(status_code(&e), Some(tonic::Code::Unavailable), "{e}");
                failures += 1;
                let (status, body) = server.http_get("/readyz");
                if status == 503 {
                    saw_503 = true;
                    assert!(String::from_utf8_lossy(&body).contains("cannot commit"));
                }
            }
        }
        sent.push(s);
        if failures >= 40 {
            break;
        }
    }
    let acked = sent.iter().filter(|s| s.acked.is_some()).count();
    eprintln!("{acked} acknowledged, {failures} refused");
    assert!(failures >= 40, "the disk never filled");
    assert!(acked > 100, "only {acked} uploads fitted");
    assert!(saw_503, "/readyz never reported the failing store");

    // More space without a restart: the server recovers by itself.
    fs.resize(64);
    wait_readyz(&server, 200, Duration::from_secs(15));
    for n in 4000..4010 {
        let mut s = Sent::new(n, pose(n), 500);
        s.acked = Some(s.send(&mut conn, false).await.unwrap().0);
        sent.push(s);
    }
    drop(conn);
    server.kill9();

    let server = ServerProcess::start(&db, &args);
    check_after_restart(&server, &sent).await;
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_checkpoint_path_fails_visibly_and_loses_nothing() {
    let fs = Tmpfs::mount(16);
    let db = fs.path().join("full.db");
    // Uploads stop at the reserve; checkpoints (every 6 s: the 120 uploads below must fit
    // before the first, on a debug build beside other tests) still write and hit the full disk.
    let args = [
        "--disk-reserve-mb",
        "1",
        "--checkpoint-interval-ms",
        "6000",
        "--checkpoint-uploads",
        "1",
    ];
    let server = ServerProcess::start(&db, &args);
    let started = Instant::now();
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "full", &Policy::paper()).await;
    // Each upload 100 m from the last: every one dirties tiles of its own.
    let pose = |n: usize| Pose2::new(100.0 * n as f64, 7.0, 0.3).unwrap();
    let mut sent = Vec::new();
    for n in 0..120 {
        let mut s = Sent::new(n, pose(n), 300);
        s.acked = Some(s.send(&mut conn, true).await.unwrap().0);
        sent.push(s);
    }
    eprintln!("120 uploads in {:.2} s", started.elapsed().as_secs_f64());
    assert!(
        started.elapsed() < Duration::from_millis(5000),
        "the uploads outlasted the first checkpoint interval; the test would not reach the \
         checkpoint path"
    );
    let filler = fs.fill();

    // Below the reserve: refused before the database, with a clear status.
    let mut refused = Sent::new(500, pose(500), 300);
    let e = refused.send(&mut conn, true).await.unwrap_err();
    assert_eq!(status_code(&e), Some(tonic::Code::ResourceExhausted), "{e}");
    assert!(e.to_string().contains("reserve"), "{e}");
    refused.acked = None;
    sent.push(refused);
    let body = wait_readyz(&server, 503, Duration::from_secs(2));
    assert!(body.contains("reserve"), "{body}");
    let (_, metrics) = server.http_get("/metrics");
    let metrics = String::from_utf8_lossy(&metrics).to_string();
    assert!(
        metrics
            .lines()
            .any(|l| l.starts_with("hrmap_disk_free_bytes ")),
        "{metrics}"
    );

    // The checkpoint fails on the full disk and says so.
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if server.metric("hrmap_store_failing") == 1.0 {
            break;
        }
        assert!(Instant::now() < deadline, "the checkpoint never failed");
        std::thread::sleep(Duration::from_millis(100));
    }
    let body = wait_readyz(&server, 503, Duration::from_secs(1));
    assert!(body.contains("cannot commit: checkpoint"), "{body}");

    // Space back: the next checkpoint commits and the server is ready again.
    std::fs::remove_file(&filler).unwrap();
    wait_readyz(&server, 200, Duration::from_secs(15));
    for n in 120..130 {
        let mut s = Sent::new(n, pose(n), 300);
        s.acked = Some(s.send(&mut conn, true).await.unwrap().0);
        sent.push(s);
    }
    // Full again, then a crash: the restart must still have everything acknowledged.
    let _filler = fs.fill();
    drop(conn);
    std::thread::sleep(Duration::from_millis(6500));
    server.kill9();
    fs.resize(128);
    let server = ServerProcess::start(&db, &args);
    check_after_restart(&server, &sent).await;
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_default_reserve_refuses_uploads_before_a_small_disk_is_full() {
    // No reserve given: on an 8 MiB volume it is 5 % (0.4 MiB), so uploads are acknowledged
    // up to near the end and then refused with a clear status.
    let fs = Tmpfs::mount(8);
    let db = fs.path().join("full.db");
    let server = ServerProcess::start(&db, &[]);
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "full", &Policy::paper()).await;
    let pose = |n: usize| Pose2::new(10.0 + (n % 7) as f64, -3.0, 0.1).unwrap();
    let mut sent = Vec::new();
    let mut refused_by_reserve = 0;
    for n in 0..4000 {
        let mut s = Sent::new(n, pose(n), 500);
        match s.send(&mut conn, false).await {
            Ok((seq, _)) => s.acked = Some(seq),
            Err(e) => {
                let code = status_code(&e);
                assert!(
                    matches!(
                        code,
                        Some(tonic::Code::ResourceExhausted | tonic::Code::Unavailable)
                    ),
                    "{e}"
                );
                if code == Some(tonic::Code::ResourceExhausted) {
                    assert!(e.to_string().contains("reserve"), "{e}");
                    refused_by_reserve += 1;
                }
            }
        }
        sent.push(s);
        if refused_by_reserve >= 5 {
            break;
        }
    }
    let acked = sent.iter().filter(|s| s.acked.is_some()).count();
    assert!(refused_by_reserve >= 5, "the reserve never refused");
    assert!(acked > 300, "only {acked} uploads before the reserve");
    let body = wait_readyz(&server, 503, Duration::from_secs(2));
    assert!(body.contains("reserve"), "{body}");
    // More space: ready again without a restart, uploads acknowledged.
    fs.resize(64);
    wait_readyz(&server, 200, Duration::from_secs(5));
    let mut more = Sent::new(9000, pose(9000), 500);
    more.acked = Some(more.send(&mut conn, false).await.unwrap().0);
    sent.push(more);
    drop(conn);
    server.kill9();
    let server = ServerProcess::start(&db, &[]);
    check_after_restart(&server, &sent).await;
    server.terminate();
}
