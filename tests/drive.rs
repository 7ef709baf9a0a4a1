//! A vehicle drives against a real `hrmap-server` process: its priors match the map the
//! server holds, the server is killed (`kill -9`) mid-run and restarted on the same address,
//! and every upload the vehicle accepted arrives exactly once.

use std::time::Duration;

use hrmap_client::report::Freshness;
use hrmap_client::upload::Enqueued;
use hrmap_client::{DriveConfig, MapConnection, Perception, PerceptionError, Vehicle};
use hrmap_core::{
    ElementClass, MapElement, MapFrameElement, Policy, PolicyKind, Pose2, Priors, QueryPrior,
    TileMap, QUERY_CELLS,
};
use hrmap_e2e::{runtime, ServerProcess};

/// Ground truth of a straight road in the map frame along y = 20 m: two dividers, two
/// boundaries and two crossings. Perception returns it in the ego frame, missing the left
/// divider every seventh frame (so the map sees misses too).
struct RoadOracle {
    world: Vec<MapFrameElement>,
    frame: u64,
}

impl RoadOracle {
    fn new() -> Self {
        let line =
            |class, y: f64| MapFrameElement::new(class, vec![[-100.0, y], [200.0, y], [500.0, y]]);
        let crossing = |x: f64| {
            MapFrameElement::new(
                ElementClass::PedCrossing,
                vec![[x, 13.0], [x + 4.0, 13.0], [x + 4.0, 27.0], [x, 27.0]],
            )
        };
        Self {
            world: vec![
                line(ElementClass::Divider, 21.75),
                line(ElementClass::Divider, 18.25),
                line(ElementClass::Boundary, 27.0),
                line(ElementClass::Boundary, 13.0),
                crossing(60.0),
                crossing(150.0),
            ],
            frame: 0,
        }
    }
}

impl Perception for RoadOracle {
    type Frame = ();

    fn perceive(
        &mut self,
        _: &(),
        pose: &Pose2,
        _: &Priors,
    ) -> Result<Vec<MapElement>, PerceptionError> {
        let frame = self.frame;
        self.frame += 1;
        Ok(self
            .world
            .iter()
            .enumerate()
            .filter(|(i, _)| !(*i == 0 && frame % 7 == 3))
            .map(|(_, e)| MapElement::new(e.class, pose.points_map_to_ego(&e.points_map_m)))
            .collect())
    }
}

fn pose(frame: u64) -> Pose2 {
    let f = frame as f64;
    Pose2::new(
        f * 4.0,
        20.0 + 0.5 * (f * 0.3).sin(),
        0.05 * (f * 0.2).sin(),
    )
    .unwrap()
}

const FRAMES: u64 = 60;
const KILL_AT: u64 = 22;
const RESTART_AT: u64 = 36;

#[test]
fn a_vehicle_drives_through_a_server_restart_and_every_accepted_upload_arrives_once() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("drive.db");
    let mut server = Some(ServerProcess::start(&db, &[]));
    let grpc = server.as_ref().unwrap().grpc.to_string();
    let url = server.as_ref().unwrap().url();
    let rt = runtime();
    rt.block_on(async {
        let mut admin = MapConnection::builder(&url).connect().await.unwrap();
        admin
            .admin()
            .create_map_default("road", PolicyKind::Paper)
            .await
            .unwrap();

        let mut config = DriveConfig::new("road", "car-1");
        // Every frame an upload: the test follows each one.
        config.strategy = hrmap_client::upload::UploadStrategy::EveryFrame;
        config.upload_id_prefix = Some("car-1-run-1".into());
        config.refresh_timeout = Duration::from_secs(2);
        config.uploads.initial_backoff = Duration::from_millis(20);
        config.uploads.max_backoff = Duration::from_millis(200);
        let conn = MapConnection::builder(&url).connect().await.unwrap();
        let mut vehicle = Vehicle::connect(conn, RoadOracle::new(), config)
            .await
            .unwrap();

        // The map the server should hold: every accepted upload applied once, in order.
        let mut reference = TileMap::new(Policy::paper());
        let mut checked = 0;
        let mut stale = 0;
        for frame in 0..FRAMES {
            if frame == KILL_AT {
                server.take().unwrap().kill9();
            }
            if frame == RESTART_AT {
                server = Some(ServerProcess::start_on(&db, &grpc, &[]));
            }
            let up = server.is_some();
            // Every fourth frame while the server is up: let the queue drain first, so the
            // server holds exactly the uploads before this frame when the vehicle refreshes.
            let check = up && frame % 4 == 0;
            if check {
                assert!(
                    vehicle.uploads().flush(Duration::from_secs(30)).await,
                    "frame {frame}: the queue did not drain: {:?}",
                    vehicle.uploads().last_error()
                );
            }
            let p = pose(frame);
            let report = vehicle
                .step(&(), p, frame as i64 * 100_000_000)
                .await
                .unwrap();
            assert_eq!(report.enqueued, Enqueued::Accepted);
            assert_eq!(report.upload_id, format!("car-1-run-1-{frame}"));
            if check {
                assert!(
                    matches!(report.freshness, Freshness::Fresh { .. }),
                    "frame {frame}: {:?}",
                    report.freshness
                );
                let want = reference.local_values(&p);
                let priors = vehicle.priors();
                assert_eq!(priors.values, want, "frame {frame}: raw prior");
                assert_eq!(
                    priors.local,
                    want.threshold(Policy::paper().params.s_th),
                    "frame {frame}: local map"
                );
                let q = QueryPrior::from_local(&priors.local, QUERY_CELLS).unwrap();
                assert_eq!(priors.query, q, "frame {frame}: query prior");
                checked += 1;
                if frame > 8 {
                    assert!(
                        priors.query.kept() > 100,
                        "frame {frame}: the map has content"
                    );
                }
            }
            if !up {
                assert!(
                    matches!(report.freshness, Freshness::Stale { .. }),
                    "frame {frame} with the server down: {:?}",
                    report.freshness
                );
                stale += 1;
            }
            reference.apply_upload(&p, &vehicle.last_raster().pixel_masks(), frame + 1);
        }
        assert!(checked >= 10 && stale == RESTART_AT - KILL_AT);

        let stats = vehicle.shutdown(Duration::from_secs(30)).await;
        eprintln!("upload counters: {stats:?}");
        assert_eq!(stats.accepted, FRAMES);
        assert_eq!(stats.applied + stats.duplicates, FRAMES, "{stats:?}");
        assert_eq!(
            (
                stats.dropped_full,
                stats.rejected,
                stats.abandoned,
                stats.pending
            ),
            (0, 0, 0, 0),
            "{stats:?}"
        );
        assert!(stats.retries > 0, "the outage was seen: {stats:?}");

        // Exactly once: the server counts FRAMES distinct uploads and its map is the
        // reference, pixel for pixel, over the whole drive (a lost upload or one applied twice
        // would show).
        let mut admin = MapConnection::builder(&url).connect().await.unwrap();
        let info = admin.get_map("road").await.unwrap();
        assert_eq!(info.uploads, FRAMES);
        let (i0, j0, w, h) = (-150, -50, 1200, 250);
        let got = admin.get_region("road", i0, j0, w, h).await.unwrap();
        let want = reference.region(i0, j0, w, h).unwrap();
        assert_eq!(got.len(), want.len());
        let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "{diff} pixels differ from the reference map");
        assert!(want.iter().any(|&v| v > 24));
    });
    server.unwrap().terminate();
}

#[test]
fn a_vehicle_started_while_its_server_is_down_catches_up_and_invalid_uploads_are_not_retried() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("late.db");
    let first = ServerProcess::start(&db, &[]);
    let (grpc, url) = (first.grpc.to_string(), first.url());
    let rt = runtime();
    rt.block_on(async {
        let mut admin = MapConnection::builder(&url).connect().await.unwrap();
        admin
            .admin()
            .create_map_default("road", PolicyKind::Paper)
            .await
            .unwrap();
        first.terminate();

        // The vehicle starts with the server down: it drives on stale (empty) priors and
        // queues its uploads; once the server is back they all arrive.
        let mut config = DriveConfig::new("road", "car-2");
        // Every frame an upload: the test follows each one.
        config.strategy = hrmap_client::upload::UploadStrategy::EveryFrame;
        config.uploads.initial_backoff = Duration::from_millis(20);
        config.uploads.max_backoff = Duration::from_millis(100);
        let conn = MapConnection::builder(&url).lazy().unwrap();
        let mut vehicle =
            Vehicle::with_policy(conn, Policy::paper(), RoadOracle::new(), config).unwrap();
        for frame in 0..5 {
            let r = vehicle.step(&(), pose(frame), 0).await.unwrap();
            assert!(matches!(r.freshness, Freshness::Stale { .. }), "{r:?}");
            assert!(r.upload_id.starts_with("car-2-"));
        }
        let server = ServerProcess::start_on(&db, &grpc, &[]);
        for frame in 5..10 {
            vehicle.step(&(), pose(frame), 0).await.unwrap();
        }
        let stats = vehicle.shutdown(Duration::from_secs(30)).await;
        assert_eq!(
            (stats.accepted, stats.applied, stats.pending),
            (10, 10, 0),
            "{stats:?}"
        );
        let mut admin = MapConnection::builder(&url).connect().await.unwrap();
        assert_eq!(admin.get_map("road").await.unwrap().uploads, 10);

        // Uploads to a map that does not exist are rejected once, not retried forever.
        let conn = MapConnection::builder(&url).connect().await.unwrap();
        let mut config = DriveConfig::new("ghost", "car-3");
        config.strategy = hrmap_client::upload::UploadStrategy::EveryFrame;
        let mut ghost =
            Vehicle::with_policy(conn, Policy::paper(), RoadOracle::new(), config).unwrap();
        for frame in 0..3 {
            ghost.step(&(), pose(frame), 0).await.unwrap();
        }
        assert!(ghost.uploads().flush(Duration::from_secs(10)).await);
        assert!(ghost.uploads().last_error().unwrap().contains("ghost"));
        let stats = ghost.shutdown(Duration::from_secs(1)).await;
        assert_eq!(
            (stats.rejected, stats.retries, stats.applied),
            (3, 0, 0),
            "{stats:?}"
        );
        server.terminate();
    });
}

#[test]
fn the_cache_refetches_only_the_tiles_that_changed_on_a_real_server() {
    use hrmap_client::cache::CacheConfig;
    use hrmap_client::cache::TileCache;
    use hrmap_client::upload::Upload;
    use hrmap_core::{LocalRaster, TileKey};

    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("cache.db"), &[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut conn = MapConnection::builder(&server.url())
            .connect()
            .await
            .unwrap();
        conn.admin()
            .create_map_default("c", PolicyKind::Paper)
            .await
            .unwrap();
        let full = LocalRaster::from_values(vec![1; hrmap_core::LOCAL_LEN]).unwrap();
        let mut n = 0;
        let mut upload = |pose: Pose2| {
            n += 1;
            let id = format!("u{n}");
            let mut conn = conn.clone();
            let raster = full.clone();
            async move {
                let up = Upload {
                    map: "c",
                    vehicle_id: "t",
                    upload_id: &id,
                    timestamp_ns: 0,
                    pose,
                    raster: &raster,
                };
                conn.upload(&up, true).await.unwrap();
            }
        };
        // The window at `a` covers tiles (0,0) and (1,0); the one at `b` covers (1,0), (2,0).
        let a = Pose2::new(76.8, 30.0, 0.0).unwrap();
        let b = Pose2::new(150.0, 30.0, 0.0).unwrap();
        upload(a).await;
        let mut cache = TileCache::new(CacheConfig {
            prefetch_ahead_m: 0.0,
            ..CacheConfig::default()
        })
        .unwrap();
        cache.add_map("c", Policy::paper());
        let mut c2 = MapConnection::builder(&server.url())
            .connect()
            .await
            .unwrap();
        assert_eq!(cache.refresh(&mut c2, "c", &a).await.unwrap().fetched, 2);
        assert_eq!(cache.refresh(&mut c2, "c", &a).await.unwrap().fetched, 0);
        let (v00, v10) = (
            cache.version("c", TileKey::new(0, 0)),
            cache.version("c", TileKey::new(1, 0)),
        );
        upload(b).await;
        assert_eq!(cache.refresh(&mut c2, "c", &a).await.unwrap().fetched, 1);
        assert_eq!(cache.version("c", TileKey::new(0, 0)), v00);
        assert!(cache.version("c", TileKey::new(1, 0)) > v10);
        let s = cache.stats();
        assert_eq!((s.refreshes, s.fetched_tiles), (3, 3));
    });
}
