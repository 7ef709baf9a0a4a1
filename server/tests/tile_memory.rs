//! A bounded tile memory (`Config::tile_memory_mb`) against a real in-process server and a real
//! SQLite file: uploads spread over far more tiles than the bound holds are acknowledged, the
//! tiles in memory stay within the bound, and every tile, read or merged into after it was
//! evicted, equals an unbounded in-memory reference built from the same uploads in commit
//! order; after a restart under the same bound (tiles loaded lazily) too.

mod common;

use hrmap_test_support::both_backends;

use common::{http_get, start_db, TestDb};
use hrmap_client::connection::TileSelector;
use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2, Tile, TileKey, TileMap};

/// A raster with a few lines, different per upload.
fn raster(n: u64) -> LocalRaster {
    let mut r = LocalRaster::zeros();
    for k in 0..3 {
        let c = ((n * 13 + k as u64 * 29) % 97) as usize;
        for row in 0..200 {
            r.set(k, row, c, 1);
            r.set(k, row, (c + 1) % 100, 1);
        }
    }
    r
}

/// Uploads `poses` (ids from `first`) and applies each to `reference` with its acknowledged seq.
async fn upload_all(
    conn: &mut MapConnection,
    reference: &mut TileMap,
    poses: &[Pose2],
    first: u64,
) {
    assert!(!poses.is_empty());
    for (n, pose) in poses.iter().enumerate() {
        let n = first + n as u64;
        let r = raster(n);
        let id = format!("u{n}");
        let ack = conn
            .upload(
                &Upload {
                    map: "m",
                    vehicle_id: "v",
                    upload_id: &id,
                    timestamp_ns: n as i64,
                    pose: *pose,
                    raster: &r,
                },
                true,
            )
            .await
            .unwrap();
        assert!(!ack.duplicate);
        reference.apply_upload(pose, &r.pixel_masks(), ack.seq);
    }
}

/// Every tile of the reference read back from the server, planes and version.
async fn assert_tiles_equal(conn: &mut MapConnection, reference: &TileMap) {
    let keys: Vec<TileKey> = reference.iter().map(|(k, _, _)| k).collect();
    assert!(keys.len() > 40, "the uploads touch {} tiles", keys.len());
    for chunk in keys.chunks(64) {
        let reply = conn
            .get_tiles("m", &TileSelector::Keys(chunk.to_vec()), &[])
            .await
            .unwrap();
        assert_eq!(reply.tiles.len(), chunk.len());
        for (key, version, zstd) in &reply.tiles {
            let tile = Tile::decode_zstd(zstd).unwrap();
            let (_, want, want_version) = reference.iter().find(|(k, _, _)| k == key).unwrap();
            assert_eq!(*version, want_version, "version of tile {key}");
            assert!(tile.as_bytes() == want.as_bytes(), "planes of tile {key}");
        }
    }
    // A region across evicted and resident tiles.
    let (i0, j0) = (keys[0].i0() - 300, keys[0].j0() - 100);
    let got = conn.get_region("m", i0, j0, 1200, 500).await.unwrap();
    assert!(
        got == reference.region(i0, j0, 1200, 500).unwrap(),
        "region"
    );
}

/// The value of metric `name` for map `m` in the server's /metrics.
async fn metric(http: std::net::SocketAddr, name: &str) -> u64 {
    let (status, body) = http_get(http, "/metrics").await;
    assert_eq!(status, 200);
    let prefix = format!("{name}{{map=\"m\"}} ");
    body.lines()
        .find_map(|l| l.strip_prefix(&prefix))
        .unwrap_or_else(|| panic!("{name} in {body}"))
        .trim()
        .parse()
        .unwrap()
}

/// Tiles in memory once the merger's eviction after the last acknowledged batch has run: the
/// merger answers a batch's uploads before it evicts (the bound holds between batches), so a
/// read right after an acknowledgement may see the batch's tiles before they are evicted. Polls
/// for up to 10 s while the count is above `bound`, then returns it.
async fn settled_in_memory(http: std::net::SocketAddr, bound: u64) -> u64 {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let n = metric(http, "hrmap_tiles_in_memory").await;
        if n <= bound || std::time::Instant::now() > deadline {
            return n;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

both_backends!(
    evicted_tiles_read_and_merge_exactly_and_survive_a_restart,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn evicted_tiles_read_and_merge_exactly_and_survive_a_restart(db: TestDb) {
    // 16 tiles (the least a bound keeps); the drive below covers about 100.
    let bound = |c: &mut hrmap_server::Config| {
        c.tile_memory_mb = Some(1);
        c.checkpoint_interval_ms = 200;
        c.checkpoint_uploads = 1;
    };
    let server = start_db(&db, bound).await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let mut reference = TileMap::new(Policy::paper());
    // Out along a road 4 km long and back along the same road, 20 m to the side: the way back
    // merges into tiles evicted on the way out.
    let out: Vec<Pose2> = (0..200)
        .map(|n| Pose2::new(n as f64 * 20.0, 5.0, 0.05).unwrap())
        .collect();
    let back: Vec<Pose2> = (0..200)
        .map(|n| Pose2::new(4000.0 - n as f64 * 20.0, 25.0, 3.1).unwrap())
        .collect();
    upload_all(&mut conn, &mut reference, &out, 0).await;
    let in_memory = settled_in_memory(server.http, 16).await;
    assert!(in_memory <= 16, "{in_memory} tiles in memory");
    upload_all(&mut conn, &mut reference, &back, 1000).await;
    let in_memory = settled_in_memory(server.http, 16).await;
    assert!((1..=16).contains(&in_memory), "{in_memory} tiles in memory");
    assert_eq!(
        metric(server.http, "hrmap_tiles").await,
        reference.len() as u64
    );
    assert_tiles_equal(&mut conn, &reference).await;
    let (_, body) = http_get(server.http, "/metrics").await;
    let evicted: u64 = body
        .lines()
        .find_map(|l| l.strip_prefix("hrmap_tiles_evicted_total "))
        .expect("hrmap_tiles_evicted_total")
        .trim()
        .parse()
        .unwrap();
    assert!(evicted > 50, "{evicted} tiles evicted");

    // Restart on the same database under the same bound: tiles load when needed.
    server.server.stop().await.unwrap();
    let mut config = hrmap_server::Config::new(db.url());
    bound(&mut config);
    let server = hrmap_server::spawn(config).await.unwrap();
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    assert!(metric(server.http, "hrmap_tiles_in_memory").await <= 16);
    assert_tiles_equal(&mut conn, &reference).await;
    // And merging into tiles that were only in the store.
    let again: Vec<Pose2> = (0..60)
        .map(|n| Pose2::new(n as f64 * 60.0, 15.0, -0.4).unwrap())
        .collect();
    upload_all(&mut conn, &mut reference, &again, 2000).await;
    assert_tiles_equal(&mut conn, &reference).await;
    server.stop().await.unwrap();
}
