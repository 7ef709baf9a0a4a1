//! Compact uploads (DESIGN.md "Compact uploads") against a real in-process server on both
//! backends: applied bit for bit as the frames they fuse would have been (amid window uploads,
//! after a restart's replay, with and without the vehicle's agreeing pixels left out), a retry
//! a duplicate; malformed ones refused with INVALID_ARGUMENT, changing nothing.

mod common;

use hrmap_test_support::both_backends;

use common::{assert_status, raw_client, start_db, TestDb};
use hrmap_client::upload::{CompactConfig, Compactor};
use hrmap_client::MapConnection;
use hrmap_core::{
    compress, identity_op, CompactTile, CompactUpdate, FusedOp, FusedTile, LocalRaster, Policy,
    Pose2, TileKey, TileMap,
};
use hrmap_proto::{v1, UploadRequest};
use tonic::Code::InvalidArgument;

/// The region every test compares: all tiles the frames reach.
const REGION: (i64, i64, u32, u32) = (-300, -300, 700, 600);

/// Frame `n` of a vehicle curving through four tiles around the origin, with dividers and
/// boundaries that move with it, so some pixels see both hits and misses.
fn frame(n: usize) -> (Pose2, LocalRaster) {
    let yaw = 0.4 + 0.01 * n as f64;
    let pose = Pose2::new(-40.0 + 0.8 * n as f64, -20.0 + 0.3 * n as f64, yaw).unwrap();
    let mut r = LocalRaster::zeros();
    for row in 0..200 {
        r.set(0, row, 30 + (row / 25 + n / 7) % 4, 1);
        r.set(2, row, 80 + (row + n) % 3, 1);
        if (n / 10).is_multiple_of(2) && (90..110).contains(&row) {
            r.set(1, row, 50, 1);
        }
    }
    (pose, r)
}

fn compact_request(map: &str, id: &str, pose: Pose2, update: &CompactUpdate) -> UploadRequest {
    UploadRequest {
        map: map.into(),
        vehicle_id: "veh".into(),
        upload_id: id.into(),
        timestamp_ns: 7,
        pose,
        raster: update.encode(3).into(),
        zstd: true,
        compact: true,
    }
}

async fn region(conn: &mut MapConnection, map: &str) -> Vec<u8> {
    let (i0, j0, w, h) = REGION;
    conn.get_region(map, i0, j0, w, h).await.unwrap()
}

fn reference_region(map: &TileMap) -> Vec<u8> {
    let (i0, j0, w, h) = REGION;
    map.region(i0, j0, w, h).unwrap()
}

both_backends!(
    compact_uploads_apply_exactly_as_their_frames,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn compact_uploads_apply_exactly_as_their_frames(db: TestDb) {
    let tune = |c: &mut hrmap_server::Config| c.max_message_bytes = 4 << 20;
    let server = start_db(&db, tune).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    let mut expected = Vec::new();
    for (name, policy) in [("p", Policy::paper()), ("h", Policy::hrmapnet())] {
        conn.admin().create_map(name, &policy).await.unwrap();
        // Frames 0-19 as windows, 20-59 fused (all pixels sent), 60-79 as windows, 80-119
        // fused leaving out what agrees with the map the vehicle holds (here the server's
        // own, as it is the only writer), 120-129 windows. The reference applies every frame
        // one by one.
        let mut reference = TileMap::new(policy);
        let mut held = TileMap::new(policy);
        let mut seq = 0;
        let mut compacts = 0;
        for (range, skip) in [
            (0..20, None),
            (20..60, Some(false)),
            (60..80, None),
            (80..120, Some(true)),
            (120..130, None),
        ] {
            let mut fused = skip.map(|skip_agreeing| {
                let config = CompactConfig {
                    skip_agreeing,
                    every_m: 10_000.0,
                    fusion: hrmap_client::upload::Fusion::Exact,
                    ..CompactConfig::default()
                };
                Compactor::new(policy, config).unwrap()
            });
            let mut last_pose = None;
            for n in range {
                let (pose, raster) = frame(n);
                let masks = raster.pixel_masks();
                seq += 1;
                reference.apply_upload(&pose, &masks, seq);
                last_pose = Some(pose);
                match fused.as_mut() {
                    Some(c) => c.add_frame(&pose, &masks, n as i64),
                    None => {
                        let id = format!("w{n}");
                        let up = hrmap_client::upload::Upload {
                            map: name,
                            vehicle_id: "veh",
                            upload_id: &id,
                            timestamp_ns: 5,
                            pose,
                            raster: &raster,
                        };
                        conn.upload(&up, true).await.unwrap();
                        held.apply_upload(&pose, &masks, seq);
                    }
                }
            }
            if let Some(mut c) = fused {
                let pending = c.take(&held);
                assert!(!pending.is_empty());
                for p in pending {
                    let id = format!("c{compacts}");
                    compacts += 1;
                    let req = compact_request(name, &id, last_pose.unwrap(), &p.update);
                    let ack = conn.send_upload(req.clone()).await.unwrap();
                    assert!(!ack.duplicate);
                    // A retry is a duplicate of the original and changes nothing.
                    let before = region(&mut conn, name).await;
                    let again = conn.send_upload(req).await.unwrap();
                    assert!(again.duplicate && again.seq == ack.seq);
                    assert_eq!(region(&mut conn, name).await, before);
                    held.apply_compact(&p.update, seq);
                }
            }
            let got = region(&mut conn, name).await;
            assert!(
                got == reference_region(&reference),
                "map {name}: after frames up to {seq} the server differs from the frames \
                 applied one by one"
            );
        }
        assert!(compacts >= 2);
        let want = reference_region(&reference);
        // Not all initial: the comparison saw real values.
        assert!(want.iter().any(|&v| v != policy.params.initial));
        expected.push((name, want));
    }
    // A restart replays the log (compact rows too).
    server.stop().await;
    let server = start_db(&db, tune).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    for (name, want) in expected {
        assert!(
            region(&mut conn, name).await == want,
            "map {name} after restart"
        );
    }
    server.stop().await;
}

both_backends!(
    malformed_compact_uploads_are_refused_and_change_nothing,
    flavor = "multi_thread",
    worker_threads = 2
);
async fn malformed_compact_uploads_are_refused_and_change_nothing(db: TestDb) {
    let server = start_db(&db, |c| c.max_message_bytes = 4 << 20).await;
    let mut conn = MapConnection::builder(&server.url).connect().await.unwrap();
    let policy = Policy::hrmapnet();
    conn.admin().create_map("m", &policy).await.unwrap();
    // One good compact upload first, so "nothing changed" compares real values.
    let mut fused = FusedTile::new(&policy);
    let (pose, raster) = frame(3);
    let masks = raster.pixel_masks();
    let key = TileKey::new(-1, -1);
    assert!(fused.fuse_window(key, &pose, &masks, &policy) > 0);
    let good = CompactUpdate {
        tiles: CompactTile::from_fused(key, &fused, identity_op(&policy)),
        footprint: vec![hrmap_core::FootprintPose::quantize(&pose).unwrap()],
    };
    conn.send_upload(compact_request("m", "good", pose, &good))
        .await
        .unwrap();
    let before = region(&mut conn, "m").await;
    let uploads_before = conn.get_map("m").await.unwrap().uploads;

    // Format 3 (what vehicles send): every check of its body over the wire.
    let body = good.to_listed_body();
    let with_body = |b: &[u8]| compress(b, 3);
    let count_at = 2 + 10 + 4 * good.tiles[0].palette.len();
    let with_count = |n: u32| {
        let mut b = body.clone();
        b[count_at..count_at + 4].copy_from_slice(&n.to_le_bytes());
        with_body(&b)
    };
    let mut cases: Vec<(&str, Vec<u8>, bool, &str)> = vec![
        ("not zstd", body.clone(), false, "always zstd"),
        ("garbage", b"definitely not zstd".to_vec(), true, "zstd"),
        (
            "format 4",
            with_body(&[&[4u8][..], &body[1..]].concat()),
            true,
            "format 4",
        ),
        (
            "17 tiles",
            with_body(&[&[3u8, 17][..], &body[2..]].concat()),
            true,
            "17 tiles",
        ),
        // The range coder reads zeros past the end: what it decodes then is refused.
        ("cut short", with_body(&body[..body.len() - 5]), true, ""),
        (
            "trailing",
            with_body(&[&body[..], &[0u8; 3][..]].concat()),
            true,
            "bytes after the last tile",
        ),
        (
            "header cut short",
            with_body(&body[..count_at + 2]),
            true,
            "cut short",
        ),
        (
            "count past the tile",
            with_count(u32::MAX),
            true,
            "listed pixels",
        ),
        ("count too small", with_count(3), true, ""),
        // A valid header, then far more bytes than its listed pixels could take.
        (
            "bomb",
            with_body(&[&body[..], &vec![0u8; hrmap_core::MAX_COMPACT_BODY][..]].concat()),
            true,
            "larger than",
        ),
        // Formats 1 and 2 cost every pixel of every tile they list, far more than their few
        // bytes warrant: refused before they are decoded.
        ("format 1", good.encode_plain(3), true, "cost units"),
        ("format 2", good.encode_coded(3), true, "cost units"),
        (
            "format 2 bomb",
            compress(&vec![2u8; hrmap_core::MAX_COMPACT_BODY + 4096], 19),
            true,
            "cost units",
        ),
    ];
    // An index beyond the palette.
    let mut bad_palette = body.clone();
    bad_palette[10..12].copy_from_slice(&1u16.to_le_bytes());
    cases.push(("palette of 1", with_body(&bad_palette), true, ""));
    // An operation outside hrmapnet's [2, 240]: a valid operation, the wrong map.
    let mut out_of_range = good.clone();
    out_of_range.tiles[0].palette[0] = FusedOp::new(0, 0, 255).unwrap();
    cases.push((
        "range",
        out_of_range.encode(3),
        true,
        "leaves the policy's range",
    ));
    for (what, payload, zstd, needle) in cases {
        let req = UploadRequest {
            raster: payload.into(),
            zstd,
            ..compact_request("m", what, pose, &good)
        };
        assert_status(conn.send_upload(req).await, InvalidArgument, needle);
    }
    // On the wire: an empty compact payload.
    let mut raw = raw_client(&server.url).await;
    let status = raw
        .upload(v1::UploadRequest {
            raster: Vec::new().into(),
            ..v1::UploadRequest::from(compact_request("m", "empty", pose, &good))
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), InvalidArgument, "{}", status.message());
    assert_eq!(region(&mut conn, "m").await, before);
    assert_eq!(conn.get_map("m").await.unwrap().uploads, uploads_before);
    server.stop().await;
}
