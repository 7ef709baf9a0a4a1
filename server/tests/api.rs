//! The gRPC API against a real in-process server on loopback port 0, on both backends (a real
//! SQLite file, a fresh PostgreSQL database): every bad input gets a precise status and changes
//! nothing; uploads are idempotent; tiles travel only when they changed; health and the HTTP
//! endpoints answer; compaction and the recovery replay keep the map.

mod common;

use hrmap_test_support::both_backends;

use common::{assert_status, http_get, ones, request, start_db, wire_pose, TestDb};
use hrmap_client::connection::TileSelector;
use hrmap_client::upload::Upload;
use hrmap_client::{ClientError, MapConnection};
use hrmap_core::{Policy, Pose2, PACKED_LEN};
use hrmap_proto::v1;

both_backends!(
    bad_input_gets_a_precise_status_and_changes_nothing,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn bad_input_gets_a_precise_status_and_changes_nothing(db: TestDb) {
    let server = start_db(&db, |_| {}).await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let before = conn.get_region("m", -200, -200, 400, 400).await.unwrap();
    let good = ones().to_packed();
    let pose = || wire_pose(1.0, -2.0, 0.4);
    use tonic::Code::*;

    // Map names and policies.
    assert_status(
        conn.admin().create_map("", &Policy::paper()).await,
        InvalidArgument,
        "empty",
    );
    assert_status(
        conn.admin().create_map("a/b", &Policy::paper()).await,
        InvalidArgument,
        "'/'",
    );
    assert_status(
        conn.admin().create_map("m", &Policy::hrmapnet()).await,
        AlreadyExists,
        "already exists",
    );
    let mut bad_policy = Policy::paper();
    bad_policy.params.v_min = 10;
    assert_status(
        conn.admin().create_map("p", &bad_policy).await,
        InvalidArgument,
        "initial",
    );
    assert_status(conn.get_map("nope").await, NotFound, "'nope' not found");

    // Uploads.
    let cases: Vec<(v1::UploadRequest, tonic::Code, &str)> = vec![
        (
            request("m", "a", pose(), good[..7499].to_vec(), false),
            InvalidArgument,
            "7500",
        ),
        (
            request("m", "b", pose(), [good.clone(), vec![0]].concat(), false),
            InvalidArgument,
            "7500",
        ),
        (
            request("m", "c", pose(), b"\x28\xb5\x2f\xfdgarbage".to_vec(), true),
            InvalidArgument,
            "zstd",
        ),
        // A bomb: 40 bytes that expand to 10 MB.
        (
            request(
                "m",
                "d",
                pose(),
                hrmap_core::compress(&vec![0; 10_000_000], 19),
                true,
            ),
            InvalidArgument,
            "7500",
        ),
        (
            request(
                "m",
                "e",
                pose(),
                hrmap_core::compress(&good[..7000], 1),
                true,
            ),
            InvalidArgument,
            "7500",
        ),
        (
            request("m", "f", wire_pose(f64::NAN, 0.0, 0.0), good.clone(), false),
            InvalidArgument,
            "x_m",
        ),
        (
            request(
                "m",
                "g",
                wire_pose(0.0, f64::INFINITY, 0.0),
                good.clone(),
                false,
            ),
            InvalidArgument,
            "y_m",
        ),
        (
            request(
                "m",
                "h",
                wire_pose(0.0, 0.0, f64::NEG_INFINITY),
                good.clone(),
                false,
            ),
            InvalidArgument,
            "yaw_rad",
        ),
        (
            request("m", "i", wire_pose(1e12, 0.0, 0.0), good.clone(), false),
            InvalidArgument,
            "range",
        ),
        (
            request("m", "j", None, good.clone(), false),
            InvalidArgument,
            "pose",
        ),
        (
            request("m", "", pose(), good.clone(), false),
            InvalidArgument,
            "upload_id",
        ),
        (
            request("missing", "k", pose(), good.clone(), false),
            NotFound,
            "'missing' not found",
        ),
    ];
    for (req, code, needle) in cases {
        assert_status(conn.upload_raw(req).await, code, needle);
    }
    // Over the message size limit (64 KiB here): refused, the server stays up.
    let big = request("m", "l", pose(), vec![0; 100_000], false);
    match conn.upload_raw(big).await {
        Err(ClientError::Status { code, .. }) => {
            assert!(matches!(code, OutOfRange | ResourceExhausted), "{code:?}")
        }
        other => panic!("oversized message accepted: {other:?}"),
    }

    // Tiles and regions.
    assert_status(
        conn.get_region("m", 0, 0, 0, 5).await,
        InvalidArgument,
        "empty",
    );
    assert_status(
        conn.get_region("m", 0, 0, 5000, 5000).await,
        InvalidArgument,
        "exceeds",
    );
    assert_status(
        conn.get_region("m", i64::MAX - 10, 0, 5, 5).await,
        InvalidArgument,
        "range",
    );
    let keys = TileSelector::Keys((0..300).map(|i| hrmap_core::TileKey::new(i, 0)).collect());
    assert_status(
        conn.get_tiles("m", &keys, &[]).await,
        InvalidArgument,
        "at most",
    );
    let mut raw = common::raw_client(&server.url).await;
    let no_selector = v1::GetTilesRequest {
        map: "m".into(),
        selector: None,
        have: vec![],
    };
    let status = raw.get_tiles(no_selector).await.unwrap_err();
    assert_eq!(status.code(), InvalidArgument);
    assert!(
        status.message().contains("selector"),
        "{}",
        status.message()
    );
    let origin = TileSelector::Pose(Pose2::new(0.0, 0.0, 0.0).unwrap());
    assert_status(conn.get_tiles("zz", &origin, &[]).await, NotFound, "'zz'");

    // Nothing changed, and a good upload still works.
    let info = conn.get_map("m").await.unwrap();
    assert_eq!((info.uploads, info.tiles), (0, 0));
    assert_eq!(
        conn.get_region("m", -200, -200, 400, 400).await.unwrap(),
        before
    );
    let raster = ones();
    let up = Upload {
        map: "m",
        vehicle_id: "veh",
        upload_id: "ok",
        timestamp_ns: 0,
        pose: Pose2::new(1.0, -2.0, 0.4).unwrap(),
        raster: &raster,
    };
    assert!(!conn.upload(&up, true).await.unwrap().duplicate);
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 1);
    server.stop().await;
}

both_backends!(
    uploads_are_idempotent_and_tiles_travel_only_when_changed,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn uploads_are_idempotent_and_tiles_travel_only_when_changed(db: TestDb) {
    let server = start_db(&db, |_| {}).await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let raster = ones();
    let pose = Pose2::new(0.05, -0.1, 0.6).unwrap();
    let up = |id: &'static str, pose: Pose2| Upload {
        map: "m",
        vehicle_id: "veh",
        upload_id: id,
        timestamp_ns: 0,
        pose,
        raster: &raster,
    };
    let first = conn.upload(&up("u1", pose), true).await.unwrap();
    let again = conn.upload(&up("u1", pose), false).await.unwrap();
    assert!(!first.duplicate && again.duplicate);
    assert_eq!(first.seq, again.seq);
    // Applied once: S+ = 30, not 60.
    let region = conn.get_region("m", -1, -1, 1, 1).await.unwrap();
    assert_eq!(region, vec![30, 30, 30]);
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 1);

    // By pose: four tiles around the origin; with their versions held, nothing travels.
    let sel = TileSelector::Pose(pose);
    let reply = conn.get_tiles("m", &sel, &[]).await.unwrap();
    assert_eq!(reply.tiles.len(), 4);
    let have: Vec<_> = reply.tiles.iter().map(|(k, v, _)| (*k, *v)).collect();
    assert!(conn
        .get_tiles("m", &sel, &have)
        .await
        .unwrap()
        .tiles
        .is_empty());
    // An upload far east changes only tile (1, 0)... and those it covers; the others stay.
    let east = Pose2::new(100.0, 30.0, 0.0).unwrap();
    conn.upload(&up("u2", east), true).await.unwrap();
    let reply = conn.get_tiles("m", &sel, &have).await.unwrap();
    let changed: Vec<_> = reply.tiles.iter().map(|(k, _, _)| *k).collect();
    let east_tiles = hrmap_core::covering_tiles(&east);
    assert!(
        changed.iter().all(|k| east_tiles.contains(k)),
        "{changed:?}"
    );
    // By list, including a tile never written (version 0, not sent).
    let far = hrmap_core::TileKey::new(-1000, 1000);
    let reply = conn
        .get_tiles(
            "m",
            &TileSelector::Keys(vec![far, hrmap_core::TileKey::new(0, 0)]),
            &[],
        )
        .await
        .unwrap();
    assert_eq!(reply.tiles.len(), 1);
    assert_eq!(reply.versions[0], (far, 0));
    server.stop().await;
}

both_backends!(
    health_and_http_endpoints,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn health_and_http_endpoints(db: TestDb) {
    let server = start_db(&db, |_| {}).await;
    let channel = tonic::transport::Endpoint::from_shared(server.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    for service in ["hrmap.v1.MapService", ""] {
        let status = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner()
            .status;
        let serving = tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
        assert_eq!(status, serving, "service '{service}'");
    }
    // Reflection lists the API, as grpcurl asks it.
    use tonic_reflection::pb::v1::{
        server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        ServerReflectionRequest,
    };
    let mut reflection = ServerReflectionClient::new(channel);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("no service list: {reply:?}");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"hrmap.v1.MapService"), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health"), "{names:?}");
    let (code, body) = http_get(server.http, "/readyz").await;
    assert_eq!((code, body.as_str()), (200, "ready\n"));
    let (code, body) = http_get(server.http, "/maps/x/tiles/a/b.png").await;
    assert_eq!(code, 400, "{body}");
    let (code, body) = http_get(server.http, "/metrics").await;
    assert_eq!(code, 200);
    for name in [
        "hrmap_uploads_total",
        "hrmap_upload_latency_seconds_bucket",
        "hrmap_commit_seconds_count",
    ] {
        assert!(body.contains(name), "{name} missing from /metrics");
    }
    assert_eq!(PACKED_LEN, 7500);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn spawn_reports_why_a_server_cannot_start() {
    let err = hrmap_server::spawn(hrmap_server::Config::new("sqlite:///no-such-dir/x/y.db"))
        .await
        .err()
        .expect("no server on a missing directory");
    assert!(err.to_string().contains("cannot open database"), "{err}");
    // Nothing listens on port 1: the cause is named at once, not a pool timeout.
    let started = std::time::Instant::now();
    let err = hrmap_server::spawn(hrmap_server::Config::new("postgres://u@127.0.0.1:1/db"))
        .await
        .err()
        .expect("no server without its database");
    assert!(err.to_string().contains("Connection refused"), "{err}");
    assert!(started.elapsed() < std::time::Duration::from_secs(5));
    let err = hrmap_server::spawn(hrmap_server::Config::new("mysql://h/db"))
        .await
        .err()
        .expect("no server on an unsupported database");
    assert!(
        err.to_string().contains("use sqlite://PATH or postgres://"),
        "{err}"
    );
}

/// A PostgreSQL database that does not exist is refused with PostgreSQL's reason (the server
/// creates the schema, never the database).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn a_missing_postgres_database_is_refused_at_start() {
    let base = std::env::var(common::testdb::POSTGRES_URL_VAR).unwrap();
    let url = common::testdb::with_database(&base, "hrmap_no_such_database");
    let err = hrmap_server::spawn(hrmap_server::Config::new(url))
        .await
        .err()
        .expect("no server on a missing database");
    assert!(err.to_string().contains("does not exist"), "{err}");
}

both_backends!(
    compacted_upload_log_keeps_the_map_and_idempotency,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn compacted_upload_log_keeps_the_map_and_idempotency(test_db: TestDb) {
    let db = test_db.url().to_owned();
    let raster = ones();
    let poses: Vec<Pose2> = (0..20)
        .map(|n| Pose2::new(n as f64 * 3.0 - 20.0, -5.0, 0.1 * n as f64).unwrap())
        .collect();
    let ids: Vec<String> = (0..20).map(|n| format!("u{n}")).collect();
    let mut before = Vec::new();
    for compact in [false, true] {
        let mut config = hrmap_server::Config::new(db.clone());
        config.compact_upload_log = compact;
        let server = hrmap_server::spawn(config).await.unwrap();
        let mut conn = MapConnection::builder(&server.url())
            .connect()
            .await
            .unwrap();
        if !compact {
            conn.admin()
                .create_map("m", &Policy::paper())
                .await
                .unwrap();
            for (pose, id) in poses.iter().zip(&ids) {
                let up = Upload {
                    map: "m",
                    vehicle_id: "veh",
                    upload_id: id,
                    timestamp_ns: 0,
                    pose: *pose,
                    raster: &raster,
                };
                conn.upload(&up, true).await.unwrap();
            }
            before = conn.get_region("m", -200, -100, 400, 200).await.unwrap();
        }
        server.stop().await.unwrap();
        let store = hrmap_server::store::Store::open(&db, Some(0))
            .await
            .unwrap();
        let (rows, bytes) = store.upload_log_size().await.unwrap();
        store.close().await;
        assert_eq!(rows, 20);
        assert_eq!(bytes == 0, compact, "raster bytes left: {bytes}");
    }
    // After compaction the map is intact and the ids are remembered.
    let server = hrmap_server::spawn(hrmap_server::Config::new(db.clone()))
        .await
        .unwrap();
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    assert_eq!(
        conn.get_region("m", -200, -100, 400, 200).await.unwrap(),
        before
    );
    let up = Upload {
        map: "m",
        vehicle_id: "veh",
        upload_id: "u3",
        timestamp_ns: 0,
        pose: poses[3],
        raster: &raster,
    };
    assert!(conn.upload(&up, true).await.unwrap().duplicate);
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 20);
    server.stop().await.unwrap();
}

both_backends!(
    an_embedded_server_runs_on_a_current_thread_runtime,
    flavor = "current_thread"
);
/// `hrmap_server::spawn` is documented for embedding: it must work on whatever runtime the
/// embedder has, a current-thread one included (no `block_in_place` on any path: uploads,
/// tiles, regions, the recovery replay at start).
async fn an_embedded_server_runs_on_a_current_thread_runtime(test_db: TestDb) {
    let db = test_db.url().to_owned();
    let raster = ones();
    let pose = Pose2::new(5.0, -3.0, 0.7).unwrap();
    let region = {
        let server = hrmap_server::spawn(hrmap_server::Config::new(db.clone()))
            .await
            .unwrap();
        let mut conn =
            hrmap_test_support::connect_with_map(&server.url(), "m", &Policy::paper()).await;
        for n in 0..3 {
            let id = format!("u{n}");
            let up = Upload {
                map: "m",
                vehicle_id: "veh",
                upload_id: &id,
                timestamp_ns: 1,
                pose,
                raster: &raster,
            };
            conn.upload(&up, true).await.unwrap();
        }
        let tiles = conn
            .get_tiles("m", &TileSelector::Pose(pose), &[])
            .await
            .unwrap();
        assert!(!tiles.tiles.is_empty());
        let region = conn.get_region("m", -100, -100, 200, 200).await.unwrap();
        // Ends without a final checkpoint, so the next start replays the uploads.
        server.abort();
        region
    };
    let server = hrmap_server::spawn(hrmap_server::Config::new(db))
        .await
        .unwrap();
    let mut conn = MapConnection::builder(&server.url())
        .connect()
        .await
        .unwrap();
    assert_eq!(
        conn.get_region("m", -100, -100, 200, 200).await.unwrap(),
        region
    );
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 3);
    server.stop().await.unwrap();
}

/// Request deadlines: a call past the server's `--request-timeout-s` is answered
/// DEADLINE_EXCEEDED by the server (its own message) and counted, and the server goes on
/// serving; a client's own `grpc-timeout` bounds the call too. (That the server takes the
/// shorter of the two is a unit test of `deadline`: tonic's client enforces its deadline
/// itself, and usually first.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_call_past_its_deadline_is_deadline_exceeded() {
    let dir = tempfile::tempdir().unwrap();
    let db = format!("sqlite://{}", dir.path().join("deadline.db").display());
    let server = common::start_url(&db, |_| {}).await;
    hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    // The largest region (4096 x 4096 pixels) takes far more than a millisecond to assemble.
    let region = || v1::GetRegionRequest {
        map: "m".into(),
        i0: 0,
        j0: 0,
        width: 4096,
        height: 4096,
    };
    let mut raw = common::raw_client(&server.url).await;
    let mut req = tonic::Request::new(region());
    req.set_timeout(std::time::Duration::from_millis(1));
    let e = raw.get_region(req).await.unwrap_err();
    // Whichever side's timer fires first: the server's answer, or tonic's own.
    assert!(
        (e.code() == tonic::Code::DeadlineExceeded && e.message().contains("no reply within 1 ms"))
            || (e.code() == tonic::Code::Cancelled && e.message().contains("Timeout expired")),
        "{e:?}"
    );
    // Without a deadline of its own, the same call is served.
    raw.get_region(region()).await.unwrap();
    server.stop().await;

    // The server's own bound applies to clients that send none.
    let server = common::start_url(&db, |c| {
        c.request_timeout_s = 0.001;
    })
    .await;
    let mut raw = common::raw_client(&server.url).await;
    let e = raw.get_region(region()).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e:?}");
    assert!(e.message().contains("no reply within 1 ms"), "{e:?}");
    let (status, metrics) = http_get(server.http, "/metrics").await;
    assert_eq!(status, 200);
    assert!(
        metrics
            .lines()
            .any(|l| l.contains("code=\"DeadlineExceeded\"") && l.ends_with(" 1")),
        "{metrics}"
    );
    server.stop().await;
}
