//! Validation against a real in-process server on a real SQLite file, one test per gap: unknown
//! policy kinds, degenerate parameters, `.`/`..`/`-` names, timestamps and yaw out of range, the
//! map bound, and a repeated upload id with other content (ALREADY_EXISTS, while the same
//! content stays an idempotent duplicate). Each refusal names the field and changes nothing.

mod common;

use hrmap_test_support::both_backends;

use common::{assert_status, ones, request, start, start_db, wire_pose, TestDb};
use hrmap_client::upload::Upload;
use hrmap_client::MapConnection;
use hrmap_core::{LocalRaster, Policy, Pose2};
use hrmap_proto::v1;
use hrmap_server::store::{raster_sha256, Committed, NewUpload, Store};
use tonic::Code::{AlreadyExists, InvalidArgument, ResourceExhausted};

async fn map_names(conn: &mut MapConnection) -> Vec<String> {
    conn.list_maps()
        .await
        .unwrap()
        .into_iter()
        .map(|m| m.name)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_policy_kind_is_invalid_not_paper() {
    let server = start().await;
    let mut raw = common::raw_client(&server.url).await;
    let mut policy = hrmap_proto::policy_to_wire(&Policy::paper());
    policy.kind = 99;
    let status = raw
        .create_map(v1::CreateMapRequest {
            name: "m".into(),
            policy: Some(policy),
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), InvalidArgument, "{}", status.message());
    assert!(
        status.message().contains("policy.kind") && status.message().contains("99"),
        "{}",
        status.message()
    );
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    assert!(map_names(&mut conn).await.is_empty());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_that_never_change_the_map_or_never_yield_a_prior_are_invalid() {
    let server = start().await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    let mut frozen = Policy::paper();
    frozen.params.s_plus = 0;
    frozen.params.s_minus = 0;
    assert_status(
        conn.admin().create_map("frozen", &frozen).await,
        InvalidArgument,
        "never change",
    );
    let mut blind = Policy::paper();
    blind.params.s_th = 255;
    assert_status(
        conn.admin().create_map("blind", &blind).await,
        InvalidArgument,
        "policy.params.s_th",
    );
    let mut blind_hrmapnet = Policy::hrmapnet();
    blind_hrmapnet.params.s_th = blind_hrmapnet.params.v_max;
    assert_status(
        conn.admin().create_map("blind2", &blind_hrmapnet).await,
        InvalidArgument,
        "policy.params.s_th",
    );
    assert!(map_names(&mut conn).await.is_empty());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dot_and_dash_names_are_invalid() {
    let server = start().await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    for name in [".", "..", "-", "-x", ".hidden", "_"] {
        assert_status(
            conn.admin().create_map(name, &Policy::paper()).await,
            InvalidArgument,
            "must start with a letter or a digit",
        );
    }
    // Dots, dashes and underscores inside a name are fine.
    conn.admin()
        .create_map("boston-seaport_v1.2", &Policy::paper())
        .await
        .unwrap();
    assert_eq!(map_names(&mut conn).await, ["boston-seaport_v1.2"]);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timestamps_before_1970_or_after_2100_are_invalid() {
    let server = start().await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let good = ones().to_packed();
    for (n, ts) in [i64::MIN, -1, hrmap_proto::MAX_TIMESTAMP_NS + 1, i64::MAX]
        .into_iter()
        .enumerate()
    {
        let mut req = request(
            "m",
            &format!("t{n}"),
            wire_pose(1.0, 2.0, 0.1),
            good.clone(),
            false,
        );
        req.timestamp_ns = ts;
        assert_status(conn.upload_raw(req).await, InvalidArgument, "timestamp_ns");
    }
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 0);
    let mut req = request("m", "ok", wire_pose(1.0, 2.0, 0.1), good, false);
    req.timestamp_ns = 1_700_000_000_000_000_000;
    assert!(!conn.upload_raw(req).await.unwrap().duplicate);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn yaw_outside_two_turns_is_invalid() {
    let server = start().await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let good = ones().to_packed();
    for (n, yaw) in [1e300, -1e300, 13.0, -13.0].into_iter().enumerate() {
        let req = request(
            "m",
            &format!("y{n}"),
            wire_pose(1.0, 2.0, yaw),
            good.clone(),
            false,
        );
        assert_status(conn.upload_raw(req).await, InvalidArgument, "yaw_rad");
    }
    // Tile requests by pose follow the same rule.
    let far = v1::GetTilesRequest {
        map: "m".into(),
        selector: Some(v1::get_tiles_request::Selector::Pose(v1::Pose {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 1e300,
        })),
        have: vec![],
    };
    let mut raw = common::raw_client(&server.url).await;
    let status = raw.get_tiles(far).await.unwrap_err();
    assert_eq!(status.code(), InvalidArgument);
    assert!(status.message().contains("yaw_rad"), "{}", status.message());
    assert_eq!(conn.get_map("m").await.unwrap().uploads, 0);
    // Both usual conventions are in range.
    for (n, yaw) in [-std::f64::consts::PI, 1.5 * std::f64::consts::PI]
        .into_iter()
        .enumerate()
    {
        let req = request(
            "m",
            &format!("ok{n}"),
            wire_pose(1.0, 2.0, yaw),
            good.clone(),
            false,
        );
        conn.upload_raw(req).await.unwrap();
    }
    server.stop().await;
}

both_backends!(
    the_number_of_maps_is_bounded,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn the_number_of_maps_is_bounded(db: TestDb) {
    let server = start_db(&db, |c| c.max_maps = 3).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    for name in ["a", "b", "c"] {
        conn.admin()
            .create_map(name, &Policy::paper())
            .await
            .unwrap();
    }
    assert_status(
        conn.admin().create_map("d", &Policy::paper()).await,
        ResourceExhausted,
        "--max-maps",
    );
    // A taken name is still ALREADY_EXISTS, not the bound.
    assert_status(
        conn.admin().create_map("a", &Policy::paper()).await,
        AlreadyExists,
        "already exists",
    );
    assert_eq!(map_names(&mut conn).await, ["a", "b", "c"]);
    server.stop().await;
}

fn upload<'a>(id: &'a str, pose: Pose2, raster: &'a LocalRaster) -> Upload<'a> {
    Upload {
        map: "m",
        vehicle_id: "veh",
        upload_id: id,
        timestamp_ns: 5,
        pose,
        raster,
    }
}

both_backends!(
    a_repeated_upload_id_with_other_content_is_already_exists,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn a_repeated_upload_id_with_other_content_is_already_exists(db: TestDb) {
    // With compaction, so the stored rasters of the first uploads are gone by the time the
    // repeats arrive: the comparison runs on the kept hash.
    let server = start_db(&db, |c| {
        c.compact_upload_log = true;
        c.checkpoint_interval_ms = 50;
        c.checkpoint_uploads = 1;
    })
    .await;
    let mut conn = hrmap_test_support::connect_with_map(&server.url, "m", &Policy::paper()).await;
    let pose = Pose2::new(3.0, -4.0, 0.2).unwrap();
    let raster = ones();
    let first = conn
        .upload(&upload("u1", pose, &raster), true)
        .await
        .unwrap();
    assert!(!first.duplicate);
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let before = conn.get_region("m", -200, -200, 400, 400).await.unwrap();

    // The same content, compressed or not: an idempotent duplicate with the original's seq.
    for compress in [true, false] {
        let again = conn
            .upload(&upload("u1", pose, &raster), compress)
            .await
            .unwrap();
        assert!(again.duplicate);
        assert_eq!(again.seq, first.seq);
    }
    // Another pose, or another raster: refused.
    let moved = Pose2::new(3.0, -4.0, 0.2 + 1e-9).unwrap();
    assert_status(
        conn.upload(&upload("u1", moved, &raster), true).await,
        AlreadyExists,
        "different pose or raster",
    );
    let mut other = ones();
    other.set(2, 10, 10, 0);
    assert_status(
        conn.upload(&upload("u1", pose, &other), true).await,
        AlreadyExists,
        "'u1'",
    );
    let info = conn.get_map("m").await.unwrap();
    assert_eq!(info.uploads, 1);
    assert_eq!(
        conn.get_region("m", -200, -200, 400, 400).await.unwrap(),
        before
    );
    server.stop().await;
}

fn new_upload(map_id: i64, id: &str, x_m: f64, raster: &LocalRaster) -> NewUpload {
    let packed = raster.to_packed();
    NewUpload {
        map_id,
        upload_id: id.into(),
        vehicle_id: "veh".into(),
        timestamp_ns: 1,
        pose: Pose2::new(x_m, 0.0, 0.0).unwrap(),
        raster_sha256: raster_sha256(&packed),
        raster: packed.into(),
        raster_zstd: false,
        compact: false,
        buckets: hrmap_server::cluster::partition::upload_mask(
            map_id,
            &Pose2::new(x_m, 0.0, 0.0).unwrap(),
        ),
    }
}

both_backends!(
    repeats_inside_one_group_commit_are_duplicates_or_conflicts,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn repeats_inside_one_group_commit_are_duplicates_or_conflicts(db: TestDb) {
    let store = Store::open(db.url(), Some(0)).await.unwrap();
    let map = store.create_map("m", &Policy::paper()).await.unwrap();
    let raster = ones();
    let a = new_upload(map.id, "a", 1.0, &raster);
    let a_again = new_upload(map.id, "a", 1.0, &raster);
    let a_moved = new_upload(map.id, "a", 2.0, &raster);
    let b = new_upload(map.id, "b", 1.0, &raster);
    let out = store
        .commit_uploads(&[&a, &a_again, &a_moved, &b])
        .await
        .unwrap();
    assert!(matches!(out[0], Committed::New(_)), "{out:?}");
    assert_eq!(out[1], Committed::Duplicate(out[0].seq()));
    assert_eq!(out[2], Committed::Conflict(out[0].seq()));
    assert!(
        matches!(out[3], Committed::New(s) if s > out[0].seq()),
        "{out:?}"
    );
    // And against the stored rows in a later batch.
    let out = store.commit_uploads(&[&a_moved, &a_again]).await.unwrap();
    assert!(matches!(out[0], Committed::Conflict(_)), "{out:?}");
    assert!(matches!(out[1], Committed::Duplicate(_)), "{out:?}");
    assert_eq!(store.upload_log_size().await.unwrap().0, 2);
    store.close().await;
}
