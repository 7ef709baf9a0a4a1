//! Compact uploads on a two-node cluster (one fresh PostgreSQL database): a vehicle sends
//! compact uploads through one node and window uploads through the other, over two areas far
//! apart (different partition blocks); both nodes serve the map the frames define, bit for
//! bit (the core's reference applying every frame one by one), before and after a restart.

use hrmap_client::connection::UploadRequest;
use hrmap_client::upload::{CompactConfig, Compactor, Upload};
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2, TileMap};
use hrmap_e2e::{hrmap_ok, random_raster, ServerProcess, TestDb};

/// The two areas, metres: around the origin, and 5 km away.
const AREAS: [(f64, f64); 2] = [(0.0, 0.0), (5000.0, -3000.0)];

fn frame(n: usize) -> (Pose2, LocalRaster) {
    let (x0, y0) = AREAS[(n / 30) % 2];
    let k = (n % 30) as f64;
    let pose = Pose2::new(x0 - 20.0 + 1.5 * k, y0 + 0.4 * k, 0.2 + 0.02 * k).unwrap();
    (pose, random_raster(n as u64 + 77, 40))
}

/// The global pixel `(i0, j0)` of the 800 x 800 region read around an area.
fn region_origin((x0, y0): (f64, f64)) -> (i64, i64) {
    ((x0 / 0.3) as i64 - 400, (y0 / 0.3) as i64 - 400)
}

async fn regions(url: &str) -> Vec<Vec<u8>> {
    let mut conn = MapConnection::builder(url).connect().await.unwrap();
    let mut out = Vec::new();
    for area in AREAS {
        let (i0, j0) = region_origin(area);
        out.push(conn.get_region("c", i0, j0, 800, 800).await.unwrap());
    }
    out
}

fn reference_regions(map: &TileMap) -> Vec<Vec<u8>> {
    AREAS
        .iter()
        .map(|&area| {
            let (i0, j0) = region_origin(area);
            map.region(i0, j0, 800, 800).unwrap()
        })
        .collect()
}

/// Window upload `w{n}` of `vehicle` to map `c`.
async fn send_window(
    conn: &mut MapConnection,
    vehicle: &str,
    n: usize,
    timestamp_ns: i64,
    pose: Pose2,
    raster: &LocalRaster,
) {
    let id = format!("w{n}");
    let up = Upload {
        map: "c",
        vehicle_id: vehicle,
        upload_id: &id,
        timestamp_ns,
        pose,
        raster,
    };
    conn.upload(&up, true).await.unwrap();
}

/// Two nodes on one fresh PostgreSQL database, map `c` created with `policy` through a, and a
/// connection to each node.
struct Cluster {
    db: TestDb,
    a: ServerProcess,
    b: ServerProcess,
    via_a: MapConnection,
    via_b: MapConnection,
}

impl Cluster {
    async fn start(db_name: &str, policy: &str) -> Self {
        let db = TestDb::postgres(db_name);
        let a = ServerProcess::start_node(db.url(), "a", &[]);
        let b = ServerProcess::start_node(db.url(), "b", &[]);
        let url = a.url();
        hrmap_ok(&[
            "map", "create", "--server", &url, "--name", "c", "--policy", policy,
        ]);
        let via_a = MapConnection::builder(&a.url()).connect().await.unwrap();
        let via_b = MapConnection::builder(&b.url()).connect().await.unwrap();
        Self {
            db,
            a,
            b,
            via_a,
            via_b,
        }
    }
}

/// Both nodes serve `want`, and so does the cluster restarted (one node, on the same database).
async fn assert_served(db: &TestDb, a: ServerProcess, b: ServerProcess, want: &[Vec<u8>]) {
    for (node, url) in [("a", a.url()), ("b", b.url())] {
        assert!(regions(&url).await == want, "read through node {node}");
    }
    drop((a, b));
    let a = ServerProcess::start_node(db.url(), "a", &[]);
    assert!(
        regions(&a.url()).await == want,
        "after the cluster restarted"
    );
}

/// Compact upload `c{n}` of `vehicle` to map `c`.
fn compact_request(
    vehicle: &str,
    n: usize,
    timestamp_ns: i64,
    pose: Pose2,
    update: &hrmap_core::CompactUpdate,
) -> UploadRequest {
    UploadRequest {
        map: "c".into(),
        vehicle_id: vehicle.into(),
        upload_id: format!("c{n}"),
        timestamp_ns,
        pose,
        raster: update.encode(3).into(),
        zstd: true,
        compact: true,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn compact_uploads_apply_exactly_on_a_cluster() {
    let Cluster {
        db,
        a,
        b,
        mut via_a,
        mut via_b,
    } = Cluster::start("compact_cluster", "paper").await;
    let policy = Policy::paper();
    let mut reference = TileMap::new(policy);
    let config = CompactConfig {
        skip_agreeing: false,
        every_m: 10_000.0,
        fusion: hrmap_client::upload::Fusion::Exact,
        ..CompactConfig::default()
    };
    let mut compacts = 0;
    // Frames in runs of 30 (one area each): even runs fused and sent through b, odd runs as
    // windows through a.
    for run in 0..6 {
        let mut fused = Compactor::new(policy, config).unwrap();
        let mut last = None;
        for n in run * 30..(run + 1) * 30 {
            let (pose, raster) = frame(n);
            reference.apply_upload(&pose, &raster.pixel_masks(), n as u64 + 1);
            last = Some(pose);
            if run % 2 == 0 {
                fused.add_frame(&pose, &raster.pixel_masks(), n as i64);
            } else {
                send_window(&mut via_a, "veh", n, 1, pose, &raster).await;
            }
        }
        if run % 2 == 0 {
            let pending = fused.take(&TileMap::new(policy));
            assert!(!pending.is_empty());
            for p in pending {
                let req = compact_request("veh", compacts, 1, last.unwrap(), &p.update);
                compacts += 1;
                via_b.send_upload(req).await.unwrap();
            }
        }
    }
    assert!(compacts >= 3);
    let want = reference_regions(&reference);
    assert!(want.iter().all(|r| r.iter().any(|&v| v != 0)));
    assert_served(&db, a, b, &want).await;
}

/// The `fresh` policy on the same two-node cluster: three vehicles in turn, each run in its
/// own hour, windows through node a and vote-fused compact updates through node b (each sent
/// twice under new upload ids, as a vehicle repeating its uploads would); both nodes serve the
/// map the rule defines (the core's reference applying every upload with its voter, in commit
/// order), and so does the cluster after a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn fresh_maps_apply_exactly_on_a_cluster() {
    use hrmap_core::{Update, Voter};
    let Cluster {
        db,
        a,
        b,
        mut via_a,
        mut via_b,
    } = Cluster::start("fresh_cluster", "fresh").await;
    let policy = Policy::fresh();
    let mut reference = TileMap::new(policy);
    let config = CompactConfig {
        every_m: 10_000.0,
        fusion: hrmap_client::upload::Fusion::Vote { settle: 0 },
        ..CompactConfig::default()
    };
    let (mut seq, mut compacts) = (0u64, 0);
    for run in 0..6usize {
        let vehicle = ["v1", "v2", "v3"][run % 3];
        let ts = run as i64 * 3_600_000_000_000;
        let voter = Voter::of(vehicle, ts);
        let mut fused = Compactor::new(policy, config).unwrap();
        let mut last = None;
        for n in run * 30..(run + 1) * 30 {
            let (pose, raster) = frame(n);
            last = Some(pose);
            if run % 2 == 0 {
                fused.add_frame(&pose, &raster.pixel_masks(), ts);
            } else {
                send_window(&mut via_a, vehicle, n, ts, pose, &raster).await;
                seq += 1;
                let update = Update::Window {
                    pose,
                    masks: raster.pixel_masks(),
                    voter,
                };
                reference.apply_update(&update, seq);
            }
        }
        if run % 2 == 0 {
            let pending = fused.take(&reference);
            assert!(!pending.is_empty());
            for p in pending {
                for _ in 0..2 {
                    let req = compact_request(vehicle, compacts, ts, last.unwrap(), &p.update);
                    compacts += 1;
                    via_b.send_upload(req).await.unwrap();
                    seq += 1;
                    let update = Update::Compact {
                        update: p.update.clone(),
                        voter,
                    };
                    reference.apply_update(&update, seq);
                }
            }
        }
    }
    assert!(compacts >= 6);
    let want = reference_regions(&reference);
    // Priors and levels below the initial one, in both areas.
    assert!(want
        .iter()
        .all(|r| r.iter().any(|&v| v > 125) && r.iter().any(|&v| v < 42)));
    assert_served(&db, a, b, &want).await;
}
