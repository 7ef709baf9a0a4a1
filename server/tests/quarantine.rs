//! A map whose stored rows do not decode is quarantined at start: reported (ListMaps, metrics,
//! the log), served as unavailable, never written to; every other map is served as before.
//! Rows are damaged with SQL on the real SQLite file between two runs of a real server.

mod common;

use common::{assert_status, http_get, ones};
use hrmap_client::connection::TileSelector;
use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{Policy, Pose2};
use tonic::Code::{AlreadyExists, Unavailable};

async fn fill(conn: &mut MapConnection, map: &str) {
    conn.admin()
        .create_map(map, &Policy::paper())
        .await
        .unwrap();
    let raster = ones();
    for n in 0..5 {
        let id = format!("{map}-{n}");
        let up = Upload {
            map,
            vehicle_id: "veh",
            upload_id: &id,
            timestamp_ns: 1,
            pose: Pose2::new(n as f64 * 20.0, 0.0, 0.3).unwrap(),
            raster: &raster,
        };
        conn.upload(&up, true).await.unwrap();
    }
}

async fn sql(url: &str, statements: &[&str]) {
    use sqlx::Executor;
    let pool = sqlx::SqlitePool::connect(url).await.unwrap();
    for s in statements {
        pool.execute(*s).await.unwrap();
    }
    pool.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_map_with_rows_that_do_not_decode_is_quarantined_and_the_rest_served() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("q.db").display());
    let server = hrmap_server::spawn(hrmap_server::Config::new(url.clone()))
        .await
        .unwrap();
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    for map in ["good", "bad-tile", "bad-upload", "bad-policy"] {
        fill(&mut conn, map).await;
    }
    let before = conn.get_region("good", -200, -200, 800, 400).await.unwrap();
    drop(conn);
    server.stop().await.unwrap();

    sql(
        &url,
        &[
            // A tile blob that is not zstd.
            "UPDATE tiles SET data = x'00112233' WHERE map_id = \
             (SELECT id FROM maps WHERE name = 'bad-tile') AND rowid = \
             (SELECT MIN(rowid) FROM tiles WHERE map_id = (SELECT id FROM maps WHERE name = 'bad-tile'))",
            // An upload the next start must replay (checkpoint reset), whose raster is garbage.
            "UPDATE maps SET checkpoint_seq = 0 WHERE name = 'bad-upload'",
            "DELETE FROM tiles WHERE map_id = (SELECT id FROM maps WHERE name = 'bad-upload')",
            "UPDATE uploads SET raster = x'28b52ffd0000', raster_zstd = 1 WHERE upload_id = 'bad-upload-3'",
            // A policy parameter out of range.
            "UPDATE maps SET s_plus = 999 WHERE name = 'bad-policy'",
        ],
    )
    .await;

    let server = hrmap_server::spawn(hrmap_server::Config::new(url.clone()))
        .await
        .expect("the server starts despite the damaged maps");
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    let maps = conn.list_maps().await.unwrap();
    assert_eq!(maps.len(), 4, "{maps:?}");
    let quarantined: Vec<(&str, &str)> = maps
        .iter()
        .filter_map(|m| Some((m.name.as_str(), m.quarantined.as_deref()?)))
        .collect();
    assert_eq!(quarantined.len(), 3, "{quarantined:?}");
    for (name, needle) in [
        ("bad-tile", "tile"),
        ("bad-upload", "upload"),
        ("bad-policy", "s_plus"),
    ] {
        let reason = quarantined
            .iter()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("{name} not quarantined: {quarantined:?}"))
            .1;
        assert!(reason.contains(needle), "{name}: {reason}");
        assert_status(conn.get_map(name).await, Unavailable, "quarantined");
        let pose = TileSelector::Pose(Pose2::new(0.0, 0.0, 0.0).unwrap());
        assert_status(
            conn.get_tiles(name, &pose, &[]).await,
            Unavailable,
            "quarantined",
        );
        let raster = ones();
        let up = Upload {
            map: name,
            vehicle_id: "veh",
            upload_id: "new",
            timestamp_ns: 1,
            pose: Pose2::new(0.0, 0.0, 0.0).unwrap(),
            raster: &raster,
        };
        assert_status(conn.upload(&up, true).await, Unavailable, "quarantined");
        assert_status(
            conn.admin().create_map(name, &Policy::paper()).await,
            AlreadyExists,
            "already exists",
        );
        let (code, _) = http_get(server.http, &format!("/maps/{name}/tiles/0/0.png")).await;
        assert_eq!(code, 503);
    }
    // The good map is served as it was, and takes uploads.
    assert_eq!(
        conn.get_region("good", -200, -200, 800, 400).await.unwrap(),
        before
    );
    assert_eq!(conn.get_map("good").await.unwrap().uploads, 5);
    let (code, body) = http_get(server.http, "/readyz").await;
    assert_eq!(code, 200, "{body}");
    let (_, metrics) = http_get(server.http, "/metrics").await;
    assert!(
        metrics.lines().any(|l| l == "hrmap_maps_quarantined 3"),
        "{metrics}"
    );
    drop(conn);
    server.stop().await.unwrap();

    // Quarantine writes nothing: the damaged rows are still there for repair.
    let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
    let s_plus: i64 = sqlx::query_scalar("SELECT s_plus FROM maps WHERE name = 'bad-policy'")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(s_plus, 999);
    pool.close().await;
}
