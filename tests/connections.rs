//! Hostile and idle connections against a real `hrmap-server` process: SIGTERM exits within the
//! drain timeout (plus a second) while a silent socket, an HTTP/2 preface alone and a half-sent
//! HTTP request are open, with every acknowledged upload stored; the handshake and idle
//! timeouts close what brings no request; the connection bound refuses what is over it.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{Policy, Pose2};
use hrmap_e2e::{random_raster, ServerProcess};

const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";
const HALF_REQUEST: &[u8] = b"GET /healthz HTTP/1.1\r\nHost: x\r\n";

fn open(addr: SocketAddr, send: &[u8]) -> TcpStream {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.write_all(send).expect("send");
    s
}

/// Whether the server closed `s` within `within` (EOF or reset), reading and discarding
/// whatever it sent first (an HTTP/2 SETTINGS frame, a 408).
fn closed_within(s: &mut TcpStream, within: Duration) -> bool {
    let deadline = Instant::now() + within;
    let mut buf = [0u8; 4096];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return false;
        }
        s.set_read_timeout(Some(left.min(Duration::from_millis(200))))
            .unwrap();
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => return true,
        }
    }
}

async fn upload(conn: &mut MapConnection, id: &str, n: usize) -> hrmap_client::Result<bool> {
    let raster = random_raster(n as u64, 60);
    let up = Upload {
        map: "m",
        vehicle_id: "veh",
        upload_id: id,
        timestamp_ns: 1,
        pose: Pose2::new(n as f64 * 0.7, 0.0, 0.2).unwrap(),
        raster: &raster,
    };
    Ok(conn.upload(&up, true).await?.duplicate)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_exits_within_the_drain_timeout_despite_hostile_connections() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("drain.db");
    // A long handshake timeout: only the drain can close the hostile sockets in time.
    let args = ["--drain-timeout-s", "2", "--handshake-timeout-s", "60"];
    let server = ServerProcess::start(&db, &args);
    MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap()
        .admin()
        .create_map("m", &Policy::paper())
        .await
        .unwrap();
    let mut hostile = vec![
        open(server.grpc, b""),
        open(server.grpc, PREFACE),
        open(server.http, HALF_REQUEST),
        open(server.http, b""),
    ];
    // Four vehicles upload until the server stops taking them.
    let acked = Arc::new(Mutex::new(Vec::new()));
    let mut vehicles = Vec::new();
    for v in 0..4 {
        let (url, acked) = (server.url(), acked.clone());
        vehicles.push(tokio::spawn(async move {
            let mut conn = MapConnection::builder(&url).connect().await.unwrap();
            for n in 0.. {
                let id = format!("v{v}-{n}");
                match upload(&mut conn, &id, v * 10_000 + n).await {
                    Ok(false) => acked.lock().unwrap().push((id, v * 10_000 + n)),
                    Ok(true) => panic!("{id} was a duplicate"),
                    Err(_) => return,
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (status, took) =
        tokio::task::spawn_blocking(move || server.terminate_within(Duration::from_secs(20)))
            .await
            .unwrap();
    for v in vehicles {
        v.await.unwrap();
    }
    assert!(status.success(), "exit status {status}");
    eprintln!("exited {:.2} s after SIGTERM", took.as_secs_f64());
    assert!(
        took <= Duration::from_secs(3),
        "took {took:?}, drain timeout 2 s"
    );
    for s in &mut hostile {
        assert!(
            closed_within(s, Duration::from_secs(1)),
            "a socket is still open"
        );
    }

    // Every acknowledged upload is stored: sent again, each is a duplicate.
    let acked = acked.lock().unwrap().clone();
    assert!(
        !acked.is_empty(),
        "nothing was acknowledged before the stop"
    );
    let server = ServerProcess::start(&db, &args);
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    for (id, n) in &acked {
        assert!(upload(&mut conn, id, *n).await.unwrap(), "{id} was lost");
    }
    // At most the one upload each vehicle had in flight is stored without its answer.
    let stored = conn.get_map("m").await.unwrap().uploads as usize;
    assert!(
        (acked.len()..=acked.len() + 4).contains(&stored),
        "{stored} stored, {} acknowledged",
        acked.len()
    );
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handshake_and_idle_timeouts_close_what_brings_no_request() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("timeouts.db");
    let server = ServerProcess::start(
        &db,
        &["--handshake-timeout-s", "1", "--idle-timeout-s", "1.5"],
    );
    // 2,000 silent sockets and the two kinds of unfinished greeting.
    let mut sockets: Vec<TcpStream> = (0..2000).map(|_| open(server.grpc, b"")).collect();
    sockets.push(open(server.grpc, PREFACE));
    sockets.push(open(server.http, HALF_REQUEST));
    sockets.push(open(server.http, b""));
    let started = Instant::now();
    for s in &mut sockets {
        let left = Duration::from_secs(4).saturating_sub(started.elapsed());
        assert!(
            closed_within(s, left),
            "a socket outlived the handshake timeout"
        );
    }
    assert!(
        server.metric(
            "hrmap_connections_closed_total{listener=\"grpc\",reason=\"handshake_timeout\"}"
        ) >= 2000.0
    );

    // A client that made a request and then went quiet is shut down after the idle timeout;
    // its next request reconnects transparently.
    let mut conn = hrmap_e2e::connect_with_map(&server.url(), "m", &Policy::paper()).await;
    tokio::time::sleep(Duration::from_millis(2500)).await;
    assert!(
        server.metric("hrmap_connections_closed_total{listener=\"grpc\",reason=\"idle\"}") >= 1.0
    );
    let mut tries = 0;
    let info = loop {
        // A request racing the GOAWAY may fail once; the client retries like a vehicle would.
        match conn.get_map("m").await {
            Ok(info) => break info,
            Err(e) if tries < 3 && e.is_transient() => tries += 1,
            Err(e) => panic!("{e}"),
        }
    };
    assert_eq!(info.name, "m");
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_bound_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("bound.db");
    let server = ServerProcess::start(
        &db,
        &["--max-connections", "4", "--handshake-timeout-s", "30"],
    );
    let held: Vec<TcpStream> = (0..4).map(|_| open(server.grpc, b"")).collect();
    std::thread::sleep(Duration::from_millis(200));
    let mut over = open(server.grpc, b"");
    assert!(
        closed_within(&mut over, Duration::from_secs(2)),
        "the fifth connection was kept"
    );
    assert!(
        server.metric("hrmap_connections_closed_total{listener=\"grpc\",reason=\"refused\"}")
            >= 1.0
    );
    assert_eq!(server.metric("hrmap_connections{listener=\"grpc\"}"), 4.0);
    // Once they are gone, clients get in again.
    drop(held);
    let deadline = Instant::now() + Duration::from_secs(5);
    while server.metric("hrmap_connections{listener=\"grpc\"}") > 0.0 {
        assert!(Instant::now() < deadline, "closed sockets still counted");
        std::thread::sleep(Duration::from_millis(50));
    }
    hrmap_e2e::connect_with_map(&server.url(), "m", &Policy::paper()).await;
    server.terminate();
}
