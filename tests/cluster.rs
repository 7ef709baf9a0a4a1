//! Three `hrmap-server` nodes on one PostgreSQL database (a fresh one per test): vehicles
//! upload through every node while nodes are killed and restarted, or paused past their
//! leases; afterwards no acknowledged upload is lost or applied twice and the map read from
//! every node equals, bit for bit, the map the log defines (the core's reference merge in the
//! log's order, and a single server rebuilding from the log alone).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2, TileMap};
use hrmap_e2e::{free_port, random_raster, PgCluster, ServerProcess, TestDb};
use sqlx::{Connection, Row};

const MAP: &str = "city";
const VEHICLES: usize = 9;
/// The region the vehicles drive in (pixels): 1.2 km x 1.2 km around the origin, which spans
/// several 614 m partition blocks.
const AREA_I0: i64 = -2400;
const AREA_SIDE: u32 = 4800;

/// Vehicle `v`'s `n`-th pose: every vehicle drives its own circle through the shared area, so
/// uploads of different vehicles overlap and the map depends on the log's order.
fn pose(v: usize, n: usize) -> Pose2 {
    let phase = v as f64 * 0.7 + n as f64 * 0.004;
    let r = 250.0 + 35.0 * v as f64;
    let heading = (phase + std::f64::consts::FRAC_PI_2 + std::f64::consts::PI)
        .rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    Pose2::new(r * phase.cos(), r * phase.sin(), heading).unwrap()
}

fn raster(v: usize, n: usize) -> LocalRaster {
    random_raster((v * 1_000_000 + n) as u64, 60)
}

fn id_of(v: usize, n: usize) -> String {
    format!("v{v}-{n}")
}

/// A node of the test cluster: its fixed gRPC port (a restart listens where clients look).
struct Node {
    id: String,
    port: u16,
    process: Option<ServerProcess>,
}

impl Node {
    fn start(db: &str, id: &str, port: u16, extra: &[&str]) -> Self {
        let mut node = Self {
            id: id.to_owned(),
            port,
            process: None,
        };
        node.restart(db, extra);
        node
    }

    fn restart(&mut self, db: &str, extra: &[&str]) {
        let addr = format!("127.0.0.1:{}", self.port);
        let mut args = vec!["--node-id", &self.id, "--advertise", &addr];
        args.extend_from_slice(extra);
        self.process = Some(ServerProcess::start_url(db, &addr, &args));
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    fn process(&self) -> &ServerProcess {
        self.process.as_ref().expect("node running")
    }
}

/// `count` nodes `n1..` on `db`, every bucket served, and the map created (paper policy).
async fn start_cluster(db: &str, count: usize, args: &[&str]) -> Vec<Node> {
    let nodes: Vec<Node> = (1..=count)
        .map(|k| Node::start(db, &format!("n{k}"), free_port(), args))
        .collect();
    wait_all_served(nodes[0].process(), None, Duration::from_secs(20));
    MapConnection::builder(&nodes[0].url())
        .connect()
        .await
        .unwrap()
        .admin()
        .create_map(MAP, &Policy::paper())
        .await
        .unwrap();
    nodes
}

/// `GET /cluster` of `node` as JSON.
fn cluster_status(node: &ServerProcess) -> serde_json::Value {
    let (status, body) = node.http_get("/cluster");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    serde_json::from_slice(&body).unwrap()
}

/// Whether every bucket has a live, ready holder other than `not`.
fn all_buckets_served(status: &serde_json::Value, not: Option<&str>) -> bool {
    let buckets = status["buckets"].as_array().unwrap();
    !buckets.is_empty()
        && buckets.iter().all(|b| {
            b["ready"].as_bool() == Some(true)
                && b["node_id"].as_str().is_some_and(|n| Some(n) != not)
        })
}

/// Waits until every bucket is served (by a node other than `not`); returns the wait.
fn wait_all_served(via: &ServerProcess, not: Option<&str>, within: Duration) -> Duration {
    let started = Instant::now();
    loop {
        if all_buckets_served(&cluster_status(via), not) {
            return started.elapsed();
        }
        assert!(
            started.elapsed() < within,
            "buckets not all served within {within:?}: {}",
            cluster_status(via)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Uploads `v{v}-{n}` through the nodes, starting at `first`, until one acknowledges it;
/// returns its sequence number.
async fn upload_until_acked(
    urls: &[String],
    conns: &mut HashMap<usize, MapConnection>,
    mut node: usize,
    v: usize,
    n: usize,
    stop: &AtomicBool,
) -> Option<u64> {
    let (id, vehicle, raster) = (id_of(v, n), format!("v{v}"), raster(v, n));
    let up = Upload {
        map: MAP,
        vehicle_id: &vehicle,
        upload_id: &id,
        timestamp_ns: n as i64,
        pose: pose(v, n),
        raster: &raster,
    };
    for attempt in 0.. {
        if attempt > 0 && stop.load(Ordering::Relaxed) && attempt > 400 {
            return None;
        }
        let conn = match conns.get_mut(&node) {
            Some(c) => c,
            None => match MapConnection::builder(&urls[node]).connect().await {
                Ok(c) => conns.entry(node).or_insert(c),
                Err(_) => {
                    node = (node + 1) % urls.len();
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        match conn.upload(&up, true).await {
            Ok(ack) => return Some(ack.seq),
            Err(_) => {
                // The node died or is taking over: try the next one with the same id.
                conns.remove(&node);
                node = (node + 1) % urls.len();
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
    unreachable!()
}

/// Vehicles upload in order, each upload to the next node, until `stop`; returns every
/// acknowledgement: id -> sequence number.
fn start_vehicles(
    urls: Vec<String>,
    stop: Arc<AtomicBool>,
) -> Vec<tokio::task::JoinHandle<Vec<(String, u64)>>> {
    (0..VEHICLES)
        .map(|v| {
            let (urls, stop) = (urls.clone(), stop.clone());
            tokio::spawn(async move {
                let mut conns = HashMap::new();
                let mut acked = Vec::new();
                let mut n = 0;
                while !stop.load(Ordering::Relaxed) {
                    match upload_until_acked(&urls, &mut conns, (v + n) % urls.len(), v, n, &stop)
                        .await
                    {
                        Some(seq) => acked.push((id_of(v, n), seq)),
                        None => break,
                    }
                    n += 1;
                }
                acked
            })
        })
        .collect()
}

/// The log of the map: `(seq, upload_id)` in sequence order.
async fn log(db: &str) -> Vec<(u64, String)> {
    let mut conn = sqlx::PgConnection::connect(db).await.unwrap();
    let rows = sqlx::query(
        "SELECT u.seq, u.upload_id FROM uploads u JOIN maps m ON m.id = u.map_id \
         WHERE m.name = $1 ORDER BY u.seq",
    )
    .bind(MAP)
    .fetch_all(&mut conn)
    .await
    .unwrap();
    let _ = conn.close().await;
    rows.iter()
        .map(|r| (r.get::<i64, _>(0) as u64, r.get::<String, _>(1)))
        .collect()
}

/// The map the log defines, merged by the core's reference in the log's order.
fn reference(log: &[(u64, String)]) -> TileMap {
    let mut map = TileMap::new(Policy::paper());
    for (seq, id) in log {
        let (v, n) = id[1..].split_once('-').unwrap();
        let (v, n): (usize, usize) = (v.parse().unwrap(), n.parse().unwrap());
        map.apply_upload(&pose(v, n), &raster(v, n).pixel_masks(), *seq);
    }
    map
}

/// Every acknowledged upload is in the log exactly once, under the acknowledged sequence
/// number, and the log holds nothing the vehicles did not send.
fn check_log(acked: &[(String, u64)], log: &[(u64, String)]) {
    assert!(!acked.is_empty() && !log.is_empty());
    let stored: HashMap<&str, u64> = log.iter().map(|(s, id)| (id.as_str(), *s)).collect();
    assert_eq!(stored.len(), log.len(), "an upload id stored twice");
    for (id, seq) in acked {
        assert_eq!(
            stored.get(id.as_str()),
            Some(seq),
            "acknowledged {id} lost or renumbered"
        );
    }
}

/// The map read from `url` equals `expected` over the vehicles' area, bit for bit.
async fn assert_map_equals(url: &str, expected: &TileMap, what: &str) {
    let mut conn = MapConnection::builder(url).connect().await.unwrap();
    let half = AREA_SIDE / 2;
    let mut known = 0;
    for (di, dj) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        let (i0, j0) = (AREA_I0 + di * half as i64, AREA_I0 + dj * half as i64);
        let got = hrmap_cli::commands::region(&mut conn, MAP, i0, j0, half, half)
            .await
            .unwrap();
        let want = expected.region(i0, j0, half, half).unwrap();
        let differ = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "{what}: {differ} pixels of quadrant ({di}, {dj}) differ from the log's map"
        );
        known += want
            .iter()
            .filter(|&&p| p != Policy::paper().params.initial)
            .count();
    }
    assert!(known > 0, "the vehicles' area holds map data");
}

/// A single server on a copy of the database without its tiles: it rebuilds the map from
/// the log alone. The cluster's nodes must be stopped (a template database has no sessions).
async fn single_node_rebuild(db: &TestDb, expected: &TileMap) {
    let copy = TestDb::postgres("cluster_rebuild");
    let name = |url: &str| {
        url.rsplit('/')
            .next()
            .unwrap()
            .split('?')
            .next()
            .unwrap()
            .to_owned()
    };
    let base = hrmap_e2e::testdb::with_database(db.url(), "postgres");
    let mut admin = sqlx::PgConnection::connect(&base).await.unwrap();
    sqlx::query(&format!("DROP DATABASE {}", name(copy.url())))
        .execute(&mut admin)
        .await
        .unwrap();
    sqlx::query(&format!(
        "CREATE DATABASE {} TEMPLATE {}",
        name(copy.url()),
        name(db.url())
    ))
    .execute(&mut admin)
    .await
    .unwrap();
    let _ = admin.close().await;
    let mut conn = sqlx::PgConnection::connect(copy.url()).await.unwrap();
    sqlx::query("DELETE FROM tiles")
        .execute(&mut conn)
        .await
        .unwrap();
    sqlx::query("UPDATE maps SET checkpoint_seq = 0")
        .execute(&mut conn)
        .await
        .unwrap();
    let _ = conn.close().await;
    let single = ServerProcess::start_url(copy.url(), "127.0.0.1:0", &[]);
    assert_map_equals(&single.url(), expected, "single-node rebuild").await;
    single.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "needs PostgreSQL: set HRMAP_TEST_POSTGRES_URL when building the tests"
)]
async fn three_nodes_survive_twenty_kill9s_with_nothing_lost_or_doubled() {
    let db = TestDb::postgres("cluster_kill");
    let args: &[&str] = &["--checkpoint-interval-ms", "300"];
    let mut nodes = start_cluster(db.url(), 3, args).await;
    let urls: Vec<String> = nodes.iter().map(Node::url).collect();
    let stop = Arc::new(AtomicBool::new(false));
    let vehicles = start_vehicles(urls.clone(), stop.clone());

    // 20 times: kill -9 a random node, measure until its buckets are served by the others,
    // restart it.
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let takeovers = Arc::new(Mutex::new(Vec::new()));
    for round in 0..20 {
        tokio::time::sleep(Duration::from_millis(200 + next() % 600)).await;
        let k = (next() % 3) as usize;
        let survivor = (k + 1) % 3;
        let held = cluster_status(nodes[survivor].process())["nodes"][k]["buckets"]
            .as_array()
            .map_or(0, Vec::len);
        nodes[k].process.take().unwrap().kill9();
        let killed = Instant::now();
        let waited = tokio::task::block_in_place(|| {
            let not = Some(nodes[k].id.as_str());
            wait_all_served(nodes[survivor].process(), not, Duration::from_secs(30))
        });
        let took = killed.elapsed().min(waited + Duration::from_millis(50));
        if held > 0 {
            takeovers.lock().unwrap().push(took.as_secs_f64());
        }
        eprintln!(
            "round {round}: killed n{} holding {held} buckets; all served again after {took:?}",
            k + 1
        );
        nodes[k].restart(db.url(), args);
        // The restarted node takes its share before the next kill.
        let (via, id) = (nodes[survivor].process(), nodes[k].id.as_str());
        tokio::task::block_in_place(|| {
            let started = Instant::now();
            while cluster_status(via)["nodes"]
                .as_array()
                .unwrap()
                .iter()
                .all(|n| n["node_id"] != id || n["ready_buckets"] == 0)
            {
                assert!(
                    started.elapsed() < Duration::from_secs(20),
                    "{id} took no share"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        });
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    stop.store(true, Ordering::Relaxed);
    let mut acked = Vec::new();
    for v in vehicles {
        acked.extend(v.await.unwrap());
    }
    let takeovers = takeovers.lock().unwrap().clone();
    let max = takeovers.iter().copied().fold(0.0, f64::max);
    let mean = takeovers.iter().sum::<f64>() / takeovers.len() as f64;
    eprintln!(
        "{} uploads acknowledged; takeover after kill -9: mean {mean:.2} s, max {max:.2} s over {} kills of a node holding buckets",
        acked.len(),
        takeovers.len()
    );
    // Each killed node held a share (the test waits for it after every restart).
    assert_eq!(takeovers.len(), 20, "kills of a node holding buckets");
    assert!(max < 10.0, "a takeover took {max:.2} s");

    let log = log(db.url()).await;
    check_log(&acked, &log);
    let expected = reference(&log);
    for node in &nodes {
        assert_map_equals(&node.url(), &expected, &format!("node {}", node.id)).await;
    }
    for node in &mut nodes {
        node.process.take().unwrap().terminate();
    }
    single_node_rebuild(&db, &expected).await;
}

/// Uploads `from..from + count` of every vehicle, first through node `via`.
async fn burst(
    urls: &[String],
    conns: &mut HashMap<usize, MapConnection>,
    from: usize,
    count: usize,
    via: usize,
) -> Vec<(String, u64)> {
    let never = AtomicBool::new(false);
    let mut out = Vec::new();
    for n in from..from + count {
        for v in 0..VEHICLES {
            let seq = upload_until_acked(urls, conns, via, v, n, &never)
                .await
                .expect("acknowledged");
            out.push((id_of(v, n), seq));
        }
    }
    out
}

/// The stored tiles' versions.
async fn tile_versions(db: &str) -> HashMap<(i64, i64), i64> {
    let mut conn = sqlx::PgConnection::connect(db).await.unwrap();
    let rows = sqlx::query("SELECT tx, ty, version FROM tiles")
        .fetch_all(&mut conn)
        .await
        .unwrap();
    let _ = conn.close().await;
    rows.iter()
        .map(|r| ((r.get(0), r.get(1)), r.get(2)))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "needs PostgreSQL: set HRMAP_TEST_POSTGRES_URL when building the tests"
)]
async fn a_node_paused_past_its_lease_writes_nothing_it_lost() {
    let db = TestDb::postgres("cluster_pause");
    let args: &[&str] = &["--checkpoint-interval-ms", "500"];
    let mut nodes = start_cluster(db.url(), 3, args).await;
    let urls: Vec<String> = nodes.iter().map(Node::url).collect();
    let mut conns = HashMap::new();
    let mut acked = Vec::new();
    // Uploads through n1 into every partition; each acknowledgement means n3 has applied
    // those of its buckets, which it has not checkpointed yet when it is paused.
    acked.extend(burst(&urls, &mut conns, 0, 20, 0).await);
    let paused = nodes[2].process().pid();
    let n3_buckets = cluster_status(nodes[0].process())["nodes"][2]["buckets"]
        .as_array()
        .unwrap()
        .len();
    assert!(n3_buckets > 0, "n3 holds buckets before the pause");
    assert!(std::process::Command::new("kill")
        .args(["-STOP", &paused.to_string()])
        .status()
        .unwrap()
        .success());
    let stopped = Instant::now();
    // The others take n3's buckets once its leases expire, and take uploads meanwhile.
    let waited = tokio::task::block_in_place(|| {
        wait_all_served(nodes[0].process(), Some("n3"), Duration::from_secs(30))
    });
    eprintln!("n3's buckets served by n1 and n2 {waited:?} after the pause");
    acked.extend(burst(&urls, &mut conns, 20, 20, 0).await);
    // Their checkpoints store the new uploads.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let before = tile_versions(db.url()).await;
    assert!(!before.is_empty());
    assert!(
        stopped.elapsed() > Duration::from_secs(3),
        "paused past its lease"
    );
    assert!(std::process::Command::new("kill")
        .args(["-CONT", &paused.to_string()])
        .status()
        .unwrap()
        .success());
    // Back: it finds its leases gone, forgets those tiles and writes none of them.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let n3 = nodes[2].process();
    let dropped = n3.metric("hrmap_cluster_buckets_dropped_total");
    assert!(
        dropped >= n3_buckets as f64,
        "n3 gave up {dropped} buckets, held {n3_buckets}"
    );
    let after = tile_versions(db.url()).await;
    for (key, version) in &before {
        assert!(
            after.get(key).is_some_and(|v| v >= version),
            "tile {key:?} went back from version {version} to {:?}",
            after.get(key)
        );
    }
    // n3 takes a share again; more uploads through it; every node serves the log's map.
    wait_all_served(nodes[0].process(), None, Duration::from_secs(20));
    acked.extend(burst(&urls, &mut conns, 40, 10, 2).await);
    let log = log(db.url()).await;
    check_log(&acked, &log);
    let expected = reference(&log);
    for node in &nodes {
        assert_map_equals(&node.url(), &expected, &format!("node {}", node.id)).await;
    }
    eprintln!(
        "fenced checkpoint writes on n3: {}",
        nodes[2]
            .process()
            .metric("hrmap_cluster_fenced_writes_total")
    );
    for node in &mut nodes {
        node.process.take().unwrap().terminate();
    }
}

/// The database restarted under the cluster: a PostgreSQL of the test's own is SIGKILLed under
/// load and started again. Uploads meanwhile fail (never acknowledged) and are retried; once it
/// is back the nodes claim the expired leases again under new epochs, replay, and acknowledge;
/// afterwards nothing acknowledged is lost and every node serves the log's map.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_database_restarting_under_the_cluster_loses_nothing() {
    let mut pg = PgCluster::start();
    let db = pg.url();
    let args: &[&str] = &["--checkpoint-interval-ms", "300"];
    let mut nodes = start_cluster(&db, 2, args).await;
    let urls: Vec<String> = nodes.iter().map(Node::url).collect();
    let stop = Arc::new(AtomicBool::new(false));
    let vehicles = start_vehicles(urls, stop.clone());
    tokio::time::sleep(Duration::from_millis(1500)).await;
    pg.kill9();
    // Down for longer than a lease: every lease has expired by the time it is back.
    tokio::time::sleep(Duration::from_secs(4)).await;
    pg.restart();
    let via = nodes[0].process();
    let waited = tokio::task::block_in_place(|| {
        let started = Instant::now();
        // /cluster itself fails until the nodes reconnect.
        loop {
            let (status, body) = via.http_get("/cluster");
            if status == 200 && all_buckets_served(&serde_json::from_slice(&body).unwrap(), None) {
                break;
            }
            assert!(
                started.elapsed() < Duration::from_secs(30),
                "not served again"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        started.elapsed()
    });
    eprintln!("every bucket served again {waited:.2?} after the database was back");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    stop.store(true, Ordering::Relaxed);
    let mut acked = Vec::new();
    for v in vehicles {
        acked.extend(v.await.unwrap());
    }
    let log = log(&db).await;
    check_log(&acked, &log);
    let expected = reference(&log);
    for node in &nodes {
        assert_map_equals(&node.url(), &expected, &format!("node {}", node.id)).await;
    }
    for node in &mut nodes {
        node.process.take().unwrap().terminate();
    }
}
