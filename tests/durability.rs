//! Durability end to end, on both backends (a SQLite file, a fresh PostgreSQL database): a
//! restart restores the exact map; `kill -9` under concurrent uploads loses no acknowledged
//! upload and applies none twice; SIGTERM drains.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2, TileMap};
use hrmap_e2e::{both_backends, random_raster, PgCluster, ServerProcess, TestDb};

const VEHICLES: usize = 16;

/// Vehicle `v`'s `n`-th pose: each vehicle drives its own stretch, 600 m from the next, so the
/// vehicles' tiles are disjoint and the map does not depend on how they interleave.
fn pose(v: usize, n: usize) -> Pose2 {
    Pose2::new(
        v as f64 * 600.0 - 4000.0 + n as f64 * 1.7,
        -250.0 + (n as f64 * 0.3).sin() * 4.0,
        // Turning steadily, wrapped into [-pi, pi) as a heading is.
        (0.05 * n as f64).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI,
    )
    .unwrap()
}

fn raster(v: usize, n: usize) -> LocalRaster {
    random_raster((v * 100_000 + n) as u64, 80)
}

async fn upload(conn: &mut MapConnection, v: usize, n: usize) -> hrmap_client::Result<bool> {
    let id = format!("v{v}-{n}");
    let vehicle = format!("v{v}");
    let raster = raster(v, n);
    let up = Upload {
        map: "crash",
        vehicle_id: &vehicle,
        upload_id: &id,
        timestamp_ns: n as i64,
        pose: pose(v, n),
        raster: &raster,
    };
    Ok(conn.upload(&up, true).await?.duplicate)
}

/// Each vehicle uploads in order until an error (the server died); returns, per vehicle, the
/// number of uploads acknowledged.
async fn drive_until_failure(url: String, start: Vec<usize>, deadline: Instant) -> Vec<usize> {
    let acked = Arc::new(Mutex::new(start.clone()));
    let mut tasks = Vec::new();
    for (v, &first) in start.iter().enumerate() {
        let (url, acked) = (url.clone(), acked.clone());
        tasks.push(tokio::spawn(async move {
            let Ok(mut conn) = MapConnection::builder(&url).connect().await else {
                return;
            };
            let mut n = first;
            while Instant::now() < deadline {
                match upload(&mut conn, v, n).await {
                    Ok(duplicate) => {
                        assert!(
                            !duplicate || n == first,
                            "v{v}-{n} acknowledged as a duplicate"
                        );
                        n += 1;
                        acked.lock().unwrap()[v] = n;
                    }
                    Err(_) => return,
                }
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let out = acked.lock().unwrap().clone();
    out
}

/// Creates the map the vehicles upload into (paper policy).
async fn create_crash_map(url: &str) {
    hrmap_e2e::connect_with_map(url, "crash", &Policy::paper()).await;
}

fn reference(acked: &[usize]) -> TileMap {
    let mut map = TileMap::new(Policy::paper());
    let mut seq = 0;
    for (v, &count) in acked.iter().enumerate() {
        for n in 0..count {
            seq += 1;
            map.apply_upload(&pose(v, n), &raster(v, n).pixel_masks(), seq);
        }
    }
    map
}

async fn assert_map_equals(url: &str, expected: &TileMap, uploads: usize) {
    let mut conn = MapConnection::builder(url).connect().await.unwrap();
    let info = conn.get_map("crash").await.unwrap();
    assert_eq!(info.uploads as usize, uploads, "uploads applied");
    for v in 0..VEHICLES {
        // The stretch vehicle v drives: x from v*600-4000-40 m, 200 m long, y around -250 m.
        let i0 = ((v as f64 * 600.0 - 4040.0) / 0.3).floor() as i64;
        let j0 = ((-250.0f64 - 40.0) / 0.3).floor() as i64;
        let got = hrmap_cli::commands::region(&mut conn, "crash", i0, j0, 700, 270)
            .await
            .unwrap();
        assert!(
            got == expected.region(i0, j0, 700, 270).unwrap(),
            "vehicle {v}'s area differs"
        );
    }
}

both_backends!(
    kill9_under_concurrent_uploads_loses_nothing_and_applies_nothing_twice,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn kill9_under_concurrent_uploads_loses_nothing_and_applies_nothing_twice(db: TestDb) {
    // Frequent checkpoints, each compacting the upload log, so kills land around both.
    kill9_rounds(
        &db,
        &[
            "--checkpoint-interval-ms",
            "150",
            "--checkpoint-uploads",
            "1",
            "--compact-upload-log",
        ],
    )
    .await
    .terminate();
}

both_backends!(
    kill9_with_evicted_tiles_loses_nothing_and_applies_nothing_twice,
    flavor = "multi_thread",
    worker_threads = 2
);
/// The same under a tile bound of 16 tiles while the vehicles cover about 60: tiles are
/// evicted (written first) and loaded again throughout, and at each start loaded lazily. On
/// PostgreSQL this is the parity check: merges and retrievals after kill -9 equal the
/// reference while tiles are evicted and reloaded.
async fn kill9_with_evicted_tiles_loses_nothing_and_applies_nothing_twice(db: TestDb) {
    let server = kill9_rounds(
        &db,
        &[
            "--checkpoint-interval-ms",
            "150",
            "--checkpoint-uploads",
            "1",
            "--compact-upload-log",
            "--tile-memory-mb",
            "1",
        ],
    )
    .await;
    // The merger evicts after it answers a batch, so the count is read once it is back within
    // the bound (or after 10 s).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let (tiles, in_memory) = loop {
        let (tiles, in_memory) = (
            server.metric("hrmap_tiles{map=\"crash\"}"),
            server.metric("hrmap_tiles_in_memory{map=\"crash\"}"),
        );
        if in_memory <= 16.0 || std::time::Instant::now() > deadline {
            break (tiles, in_memory);
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    assert!(
        tiles > 16.0 && in_memory <= 16.0,
        "{tiles} tiles, {in_memory} in memory"
    );
    server.terminate();
}

/// Three rounds of uploads from every vehicle, each ended by `kill -9`, with the map checked
/// against the reference after every restart; returns the server started after the last.
async fn kill9_rounds(db: &TestDb, args: &[&str]) -> ServerProcess {
    let start = || ServerProcess::start_url(db.url(), "127.0.0.1:0", args);
    let server = start();
    create_crash_map(&server.url()).await;

    let mut acked = vec![0usize; VEHICLES];
    let mut server = Some(server);
    for round in 0..3 {
        let s = server.take().unwrap();
        let url = s.url();
        // Kill the server at a moment unrelated to the uploads' rhythm.
        let kill_after = Duration::from_millis(700 + 350 * round);
        let killer = tokio::spawn(async move {
            tokio::time::sleep(kill_after).await;
            s.kill9();
        });
        acked =
            drive_until_failure(url, acked.clone(), Instant::now() + Duration::from_secs(30)).await;
        killer.await.unwrap();
        eprintln!(
            "round {round}: {} uploads acknowledged before the kill",
            acked.iter().sum::<usize>()
        );
        assert!(acked.iter().sum::<usize>() > 0);
        server = Some(start());
        // Whatever was in flight at the kill was committed or not: resending it (same id) settles
        // it either way; the next upload of each vehicle must then be new.
        let url = server.as_ref().unwrap().url();
        let mut conn = MapConnection::builder(&url).connect().await.unwrap();
        for (v, count) in acked.iter_mut().enumerate() {
            upload(&mut conn, v, *count).await.unwrap();
            *count += 1;
            // An upload acknowledged before the kill is a duplicate now.
            assert!(
                upload(&mut conn, v, 0).await.unwrap(),
                "v{v}-0 applied twice"
            );
        }
        assert_map_equals(&url, &reference(&acked), acked.iter().sum()).await;
    }
    let s = server.take().unwrap();
    let (status, _) = s.http_get("/readyz");
    assert_eq!(status, 200);
    s
}

both_backends!(
    restart_restores_the_exact_map,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn restart_restores_the_exact_map(db: TestDb) {
    // A long checkpoint interval: the clean stop must write the final checkpoint itself.
    let args = ["--checkpoint-interval-ms", "600000"];
    let start = || ServerProcess::start_url(db.url(), "127.0.0.1:0", &args);
    let server = start();
    let url = server.url();
    let mut conn = hrmap_e2e::connect_with_map(&url, "crash", &Policy::paper()).await;
    let acked = vec![12usize; VEHICLES];
    for (v, &count) in acked.iter().enumerate() {
        for n in 0..count {
            assert!(!upload(&mut conn, v, n).await.unwrap());
        }
    }
    let expected = reference(&acked);
    assert_map_equals(&url, &expected, acked.iter().sum()).await;
    drop(conn);
    server.terminate();

    let server = start();
    assert_map_equals(&server.url(), &expected, acked.iter().sum()).await;
    // The log goes on where it stopped.
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    let mut more = acked.clone();
    for (v, count) in more.iter_mut().enumerate() {
        assert!(
            upload(&mut conn, v, 3).await.unwrap(),
            "a stored upload id is remembered"
        );
        assert!(!upload(&mut conn, v, *count).await.unwrap());
        *count += 1;
    }
    assert_map_equals(&server.url(), &reference(&more), more.iter().sum()).await;
    // A kill -9 right after a clean restart replays from the upload log alone.
    server.kill9();
    let server = start();
    assert_map_equals(&server.url(), &reference(&more), more.iter().sum()).await;
    server.terminate();
}

both_backends!(
    sigterm_under_concurrent_uploads_drains_and_loses_nothing,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn sigterm_under_concurrent_uploads_drains_and_loses_nothing(db: TestDb) {
    let start = || ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    let server = start();
    let url = server.url();
    create_crash_map(&url).await;
    let stopper = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(800)).await;
        // A clean stop: in-flight uploads finish, the rest are refused; exit status 0.
        tokio::task::spawn_blocking(move || server.terminate())
            .await
            .unwrap();
    });
    let mut acked = drive_until_failure(
        url,
        vec![0; VEHICLES],
        Instant::now() + Duration::from_secs(30),
    )
    .await;
    stopper.await.unwrap();
    assert!(acked.iter().sum::<usize>() > 0);
    let server = start();
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    for (v, count) in acked.iter_mut().enumerate() {
        upload(&mut conn, v, *count).await.unwrap();
        *count += 1;
    }
    assert_map_equals(&server.url(), &reference(&acked), acked.iter().sum()).await;
    server.terminate();
}

/// The database killed under the server: a PostgreSQL of the test's own is SIGKILLed twice
/// while 16 vehicles upload. Uploads that meet the outage either fail with UNAVAILABLE and are
/// not acknowledged, or wait for the database (the merger waits to load evicted tiles, holding
/// back the commits behind it) and are acknowledged once it is back; `/readyz` turns 503 while
/// the database is gone and 200 once it is back, the
/// server reconnects by itself (the same process throughout), the vehicles' retries (same
/// ids) settle every upload, and afterwards every acknowledged upload is present exactly once:
/// in the server's map, and after a kill -9 of the server, in the map it replays. Under a tile
/// bound, so tiles are evicted and reloaded across the outages.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_killed_under_load_loses_nothing_and_the_server_reconnects() {
    let mut pg = PgCluster::start();
    let args = [
        "--checkpoint-interval-ms",
        "150",
        "--checkpoint-uploads",
        "1",
        "--tile-memory-mb",
        "1",
    ];
    let server = ServerProcess::start_url(&pg.url(), "127.0.0.1:0", &args);
    let url = server.url();
    create_crash_map(&url).await;
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let unavailable = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    // Acknowledged uploads whose call lasted longer than the server waits for a connection
    // (3 s): they waited out an outage.
    let waited = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut vehicles = Vec::new();
    for v in 0..VEHICLES {
        let (url, stop) = (url.clone(), stop.clone());
        let (unavailable, waited) = (unavailable.clone(), waited.clone());
        vehicles.push(tokio::spawn(async move {
            let mut conn = MapConnection::builder(&url).connect().await.unwrap();
            // At most 100 uploads: the vehicle stays on its stretch (assert_map_equals).
            let mut n = 0;
            while n < 100 && !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let sent = Instant::now();
                match upload(&mut conn, v, n).await {
                    // A retry of an upload whose commit was in doubt may be a duplicate.
                    Ok(_) => {
                        if sent.elapsed() > Duration::from_secs(3) {
                            waited.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                        n += 1;
                    }
                    Err(hrmap_client::ClientError::Status {
                        code: tonic::Code::Unavailable,
                        ..
                    }) => {
                        unavailable.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        tokio::time::sleep(Duration::from_millis(50)).await;
                    }
                    Err(e) => panic!("v{v}-{n}: {e}"),
                }
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
            n
        }));
    }
    let readyz = |want: u16, within: Duration| {
        let deadline = Instant::now() + within;
        loop {
            let (status, body) = server.http_get("/readyz");
            if status == want {
                return String::from_utf8_lossy(&body).to_string();
            }
            assert!(
                Instant::now() < deadline,
                "/readyz still {status} after {within:?}: {}",
                String::from_utf8_lossy(&body)
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    for round in 0..2 {
        tokio::time::sleep(Duration::from_millis(700)).await;
        pg.kill9();
        let why = tokio::task::block_in_place(|| readyz(503, Duration::from_secs(10)));
        eprintln!("round {round}: database killed; /readyz: {}", why.trim());
        // Down longer than the server waits for a connection (3 s): uploads fail meanwhile.
        tokio::time::sleep(Duration::from_millis(4000)).await;
        let down = Instant::now();
        pg.restart();
        tokio::task::block_in_place(|| readyz(200, Duration::from_secs(30)));
        eprintln!(
            "round {round}: database back; ready {:.2} s after its restart began",
            down.elapsed().as_secs_f64()
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let mut acked = Vec::new();
    for v in vehicles {
        acked.push(v.await.unwrap());
    }
    let refused = unavailable.load(std::sync::atomic::Ordering::Relaxed);
    let waited = waited.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "{} uploads acknowledged ({waited} after waiting out an outage), {refused} answered \
         UNAVAILABLE",
        acked.iter().sum::<usize>()
    );
    assert!(refused + waited > 0, "no upload met the outage");
    assert!(acked.iter().all(|&n| n > 0), "{acked:?}");
    assert_map_equals(&url, &reference(&acked), acked.iter().sum()).await;
    // Every acknowledged id is stored once: a repeat is a duplicate.
    let mut conn = MapConnection::builder(&url).connect().await.unwrap();
    for v in 0..VEHICLES {
        assert!(
            upload(&mut conn, v, 0).await.unwrap(),
            "v{v}-0 stored twice"
        );
    }
    drop(conn);
    // The same process served throughout, and a replay of the log gives the same map.
    server.kill9();
    let server = ServerProcess::start_url(&pg.url(), "127.0.0.1:0", &args);
    assert_map_equals(&server.url(), &reference(&acked), acked.iter().sum()).await;
    server.terminate();
}
