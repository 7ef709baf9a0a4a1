//! The `fresh` policy (DESIGN.md "Policies") against a real in-process server on both
//! backends: window and compact uploads from several vehicles and hours apply bit for bit as
//! the rule says (a vehicle's repeats within the hour change nothing), the same after a
//! restart's replay of the log; a fresh map with other parameters, and compact operations that
//! are not votes, are refused and change nothing.

mod common;

use hrmap_test_support::both_backends;

use common::{assert_status, start_db, TestDb};
use hrmap_client::upload::{CompactConfig, Compactor, Fusion};
use hrmap_client::MapConnection;
use hrmap_core::fresh::FRESH_WINDOW_NS;
use hrmap_core::{
    CompactUpdate, FusedOp, LocalRaster, Policy, PolicyKind, Pose2, TileMap, Update, Voter,
};
use hrmap_proto::UploadRequest;
use tonic::Code::InvalidArgument;

const REGION: (i64, i64, u32, u32) = (-300, -300, 700, 600);

/// Frame `n`: a vehicle driving east with a divider beside it that moves with `n`.
fn frame(n: usize) -> (Pose2, LocalRaster) {
    let pose = Pose2::new(-30.0 + 1.5 * n as f64, 5.0, 0.05).unwrap();
    let mut r = LocalRaster::zeros();
    for row in 0..200 {
        r.set(0, row, 30 + n % 3, 1);
        r.set(2, row, 90, 1);
    }
    (pose, r)
}

async fn region(conn: &mut MapConnection, map: &str) -> Vec<u8> {
    let (i0, j0, w, h) = REGION;
    conn.get_region(map, i0, j0, w, h).await.unwrap()
}

fn compact_request(
    id: &str,
    vehicle: &str,
    ts: i64,
    pose: Pose2,
    u: &CompactUpdate,
) -> UploadRequest {
    UploadRequest {
        map: "f".into(),
        vehicle_id: vehicle.into(),
        upload_id: id.into(),
        timestamp_ns: ts,
        pose,
        raster: u.encode(3).into(),
        zstd: true,
        compact: true,
    }
}

both_backends!(
    fresh_maps_count_each_vehicle_once_an_hour,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn fresh_maps_count_each_vehicle_once_an_hour(db: TestDb) {
    let tune = |c: &mut hrmap_server::Config| c.max_message_bytes = 4 << 20;
    let server = start_db(&db, tune).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    let info = conn
        .admin()
        .create_map("f", &Policy::fresh())
        .await
        .unwrap();
    assert_eq!(info.policy, Policy::fresh());
    assert_eq!(info.policy.kind, PolicyKind::Fresh);
    let mut reference = TileMap::new(Policy::fresh());
    let mut seq = 0;
    // Window uploads: vehicle a twice in hour 0 (the second changes nothing), b in hour 0, a
    // in hour 1; frames 0-9 each.
    let mut before_repeat = None;
    for (k, (vehicle, hour)) in [("a", 0i64), ("a", 0), ("b", 0), ("a", 1)]
        .into_iter()
        .enumerate()
    {
        if k == 1 {
            before_repeat = Some(region(&mut conn, "f").await);
        }
        for n in 0..10 {
            let (pose, raster) = frame(n);
            let ts = hour * FRESH_WINDOW_NS + n as i64;
            let id = format!("w{k}-{n}");
            let up = hrmap_client::upload::Upload {
                map: "f",
                vehicle_id: vehicle,
                upload_id: &id,
                timestamp_ns: ts,
                pose,
                raster: &raster,
            };
            conn.upload(&up, true).await.unwrap();
            seq += 1;
            let update = Update::Window {
                pose,
                masks: raster.pixel_masks(),
                voter: Voter::of(vehicle, ts),
            };
            reference.apply_update(&update, seq);
        }
        if k == 1 {
            assert_eq!(
                Some(region(&mut conn, "f").await),
                before_repeat,
                "vehicle a's second pass in the same hour changed the map"
            );
        }
        let (i0, j0, w, h) = REGION;
        assert!(
            region(&mut conn, "f").await == reference.region(i0, j0, w, h).unwrap(),
            "after pass {k} the server differs from the rule"
        );
    }
    // Compact uploads fused by vote: vehicle c in hour 2, then the same update again under
    // another upload id (a repeat: nothing changes), then vehicle d.
    for (k, vehicle) in ["c", "c", "d"].into_iter().enumerate() {
        let config = CompactConfig {
            every_m: 10_000.0,
            fusion: Fusion::Vote { settle: 0 },
            ..CompactConfig::default()
        };
        let mut c = Compactor::new(Policy::fresh(), config).unwrap();
        let mut last = None;
        for n in 10..20 {
            let (pose, raster) = frame(n);
            c.add_frame(&pose, &raster.pixel_masks(), n as i64);
            last = Some(pose);
        }
        let pending = c.take(&reference);
        assert!(!pending.is_empty());
        let ts = 2 * FRESH_WINDOW_NS;
        for (m, p) in pending.into_iter().enumerate() {
            // Every operation is a vote (+1 or -1) or nothing.
            assert!(p
                .update
                .tiles
                .iter()
                .all(|t| t.palette.iter().all(|op| op.add.abs() <= 1)));
            let req = compact_request(&format!("c{k}-{m}"), vehicle, ts, last.unwrap(), &p.update);
            conn.send_upload(req).await.unwrap();
            seq += 1;
            let update = Update::Compact {
                update: p.update,
                voter: Voter::of(vehicle, ts),
            };
            reference.apply_update(&update, seq);
        }
    }
    let (i0, j0, w, h) = REGION;
    let want = reference.region(i0, j0, w, h).unwrap();
    assert!(
        region(&mut conn, "f").await == want,
        "after the compact uploads"
    );
    // Levels moved both ways, and some pixel is a prior.
    assert!(want.iter().any(|&v| v > 125) && want.iter().any(|&v| v < 42));
    // A restart replays the log with each row's voter.
    server.stop().await;
    let server = start_db(&db, tune).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    assert!(region(&mut conn, "f").await == want, "after a restart");
    server.stop().await;
}

both_backends!(
    fresh_maps_refuse_other_parameters_and_operations_that_are_not_votes,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn fresh_maps_refuse_other_parameters_and_operations_that_are_not_votes(db: TestDb) {
    let server = start_db(&db, |_| {}).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    let mut other = Policy::fresh();
    other.params.s_th = 100;
    assert_status(
        conn.admin().create_map("bad", &other).await,
        InvalidArgument,
        "fresh rule's parameters",
    );
    assert!(conn.get_map("bad").await.is_err(), "the refused map exists");
    conn.admin()
        .create_map("f", &Policy::fresh())
        .await
        .unwrap();
    // A compact update shifting by 2 is not a vote.
    let mut c = Compactor::new(Policy::fresh(), CompactConfig::default()).unwrap();
    let (pose, raster) = frame(0);
    c.add_frame(&pose, &raster.pixel_masks(), 0);
    let mut update = c.take(&TileMap::new(Policy::fresh())).remove(0).update;
    let op = &mut update.tiles[0].palette;
    let last = op.len() - 1;
    op[last] = FusedOp::new(2, 0, 251).unwrap();
    let before = region(&mut conn, "f").await;
    let err = conn
        .send_upload(compact_request("bad", "a", 0, pose, &update))
        .await;
    let msg = format!("{err:?}");
    assert!(msg.contains("not a vote of the fresh rule"), "{msg}");
    assert_eq!(region(&mut conn, "f").await, before);
    assert_eq!(conn.get_map("f").await.unwrap().uploads, 0);
    server.stop().await;
}
