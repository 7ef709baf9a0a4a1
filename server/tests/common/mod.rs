//! Helpers of the server's API tests: a real in-process server on loopback port 0 on a real
//! database (a SQLite file, or a fresh PostgreSQL database: [`TestDb`]), wire requests, status
//! assertions.

#![allow(dead_code)]

use std::time::Duration;

use hrmap_client::ClientError;
use hrmap_core::LocalRaster;
use hrmap_proto::v1;

// Not every test binary uses both.
#[allow(unused_imports)]
pub use hrmap_test_support::{testdb, TestDb};

pub struct TestServer {
    pub url: String,
    pub http: std::net::SocketAddr,
    pub server: hrmap_server::RunningServer,
    pub dir: tempfile::TempDir,
}

pub async fn start() -> TestServer {
    start_with(|_| {}).await
}

/// A server on a fresh SQLite file in a temp folder, with `tune` applied to its config.
pub async fn start_with(tune: impl FnOnce(&mut hrmap_server::Config)) -> TestServer {
    let dir = tempfile::tempdir().unwrap();
    let db = format!("sqlite://{}", dir.path().join("api.db").display());
    start_on(&db, dir, tune).await
}

/// A server on the test database `db` (kept by the caller), with `tune` applied.
pub async fn start_db(db: &TestDb, tune: impl FnOnce(&mut hrmap_server::Config)) -> TestServer {
    start_on(db.url(), tempfile::tempdir().unwrap(), tune).await
}

/// A server on the database URL `db` (kept by the caller), with `tune` applied.
pub async fn start_url(db: &str, tune: impl FnOnce(&mut hrmap_server::Config)) -> TestServer {
    start_on(db, tempfile::tempdir().unwrap(), tune).await
}

async fn start_on(
    db: &str,
    dir: tempfile::TempDir,
    tune: impl FnOnce(&mut hrmap_server::Config),
) -> TestServer {
    let mut config = hrmap_server::Config::new(db);
    config.max_message_bytes = 64 * 1024;
    tune(&mut config);
    let server = tokio::time::timeout(Duration::from_secs(30), hrmap_server::spawn(config))
        .await
        .expect("server ready in time")
        .unwrap();
    TestServer {
        url: server.url(),
        http: server.http,
        server,
        dir,
    }
}

impl TestServer {
    pub async fn stop(self) {
        self.server.stop().await.unwrap();
    }
}

pub fn request(
    map: &str,
    id: &str,
    pose: Option<v1::Pose>,
    raster: Vec<u8>,
    zstd: bool,
) -> v1::UploadRequest {
    v1::UploadRequest {
        map: map.into(),
        vehicle_id: "veh".into(),
        upload_id: id.into(),
        timestamp_ns: 1,
        pose,
        raster: raster.into(),
        zstd,
        compact: false,
    }
}

/// The generated gRPC client on a fresh channel to `url`: for sending wire messages as given.
pub async fn raw_client(
    url: &str,
) -> v1::map_service_client::MapServiceClient<tonic::transport::Channel> {
    let channel = tonic::transport::Endpoint::from_shared(url.to_owned())
        .expect("server URL")
        .connect()
        .await
        .expect("connect");
    v1::map_service_client::MapServiceClient::new(channel)
}

pub fn wire_pose(x: f64, y: f64, yaw: f64) -> Option<v1::Pose> {
    Some(v1::Pose {
        x_m: x,
        y_m: y,
        yaw_rad: yaw,
    })
}

#[track_caller]
pub fn assert_status<T: std::fmt::Debug>(
    r: hrmap_client::Result<T>,
    code: tonic::Code,
    needle: &str,
) {
    match r {
        Err(ClientError::Status {
            code: c, message, ..
        }) => {
            assert_eq!(c, code, "message: {message}");
            assert!(message.contains(needle), "'{message}' lacks '{needle}'");
        }
        other => panic!("expected {code:?}, got {other:?}"),
    }
}

pub fn ones() -> LocalRaster {
    LocalRaster::from_values(vec![1; 60_000]).unwrap()
}

/// `GET http://ADDR/PATH` on a blocking thread (the server runs on the test's runtime):
/// `(status, body)`.
pub async fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, String) {
    let url = format!("http://{addr}{path}");
    let (status, body) =
        tokio::task::spawn_blocking(move || hrmap_test_support::http::get(&url, &[]))
            .await
            .unwrap()
            .unwrap();
    (status, String::from_utf8_lossy(&body).into_owned())
}
