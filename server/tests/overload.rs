//! Past capacity the server sheds load at once: with the upload queue full, an upload is
//! refused with RESOURCE_EXHAUSTED and a `retry-after-ms` hint, nothing of it is stored, and
//! every upload it accepted is applied.

mod common;

use hrmap_client::upload::Upload;
use hrmap_client::{ClientError, MapConnection};
use hrmap_core::{PolicyKind, Pose2};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_refuses_at_once_with_a_retry_hint() {
    // One upload queued at most, one per commit: a burst of 64 concurrent uploads overflows.
    burst(
        |c| {
            c.max_queued_uploads = 1;
            c.max_batch = 1;
        },
        "queued for commit",
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_uploads_in_flight_are_refused_before_decoding() {
    burst(|c| c.max_inflight_uploads = 2, "in flight").await;
}

/// 64 concurrent uploads to a server tuned by `tune`: some refused for `bound`, the others
/// applied.
async fn burst(tune: impl FnOnce(&mut hrmap_server::Config), bound: &str) {
    let server = common::start_with(tune).await;
    let mut admin = MapConnection::builder(&server.url).connect().await.unwrap();
    admin
        .admin()
        .create_map_default("busy", PolicyKind::Paper)
        .await
        .unwrap();
    let raster = common::ones();
    let mut tasks = Vec::new();
    for n in 0..64 {
        let mut conn = admin.clone();
        let raster = raster.clone();
        tasks.push(tokio::spawn(async move {
            let id = format!("u{n}");
            let up = Upload {
                map: "busy",
                vehicle_id: "v",
                upload_id: &id,
                timestamp_ns: 1,
                pose: Pose2::new(n as f64, 0.0, 0.0).unwrap(),
                raster: &raster,
            };
            let started = std::time::Instant::now();
            (conn.upload(&up, true).await, started.elapsed())
        }));
    }
    let (mut accepted, mut refused) = (0u64, 0u64);
    for t in tasks {
        match t.await.unwrap() {
            (Ok(ack), _) => {
                assert!(!ack.duplicate);
                accepted += 1;
            }
            (Err(e), took) => {
                let ClientError::Status {
                    code,
                    message,
                    retry_after,
                } = &e
                else {
                    panic!("{e}");
                };
                assert_eq!(*code, tonic::Code::ResourceExhausted, "{message}");
                assert!(message.contains("server busy"), "{message}");
                assert!(message.contains(bound), "{message}");
                assert_eq!(
                    *retry_after,
                    Some(std::time::Duration::from_millis(
                        hrmap_server::OVERLOAD_RETRY_AFTER_MS
                    ))
                );
                assert!(e.is_transient());
                // Refused without waiting for the queue.
                assert!(took < std::time::Duration::from_secs(1), "{took:?}");
                refused += 1;
            }
        }
    }
    assert!(
        accepted > 0 && refused > 0,
        "{accepted} accepted, {refused} refused"
    );
    // What was accepted is applied; what was refused left nothing.
    let info = admin.get_map("busy").await.unwrap();
    assert_eq!(info.uploads, accepted);
    let (_, metrics) = common::http_get(server.http, "/metrics").await;
    assert!(
        metrics.contains(&format!(
            "hrmap_uploads_total{{result=\"rejected\"}} {refused}"
        )),
        "{metrics}"
    );
    server.stop().await;
}
