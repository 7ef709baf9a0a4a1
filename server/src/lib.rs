//! The HRMap map service: vehicles upload local rasters with poses over gRPC; every upload is
//! committed to the database (group commit), merged into a tiled global map with the policy's
//! S+/S- update in commit order, and acknowledged; tiles are served back by pose or by list.
//!
//! [`run`] takes its listeners from the caller, so tests bind port 0 and drive a real server;
//! the `hrmap-server` binary only parses options and calls it.

mod checkpoint;
pub mod error;
mod grpc;
mod http;
mod ingest;
mod merge;
pub mod metrics;
mod picture;
mod recovery;
mod spawn;
mod state;
pub mod store;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use hrmap_proto::v1::map_service_server::MapServiceServer;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_stream::wrappers::TcpListenerStream;
use tokio_stream::StreamExt;

pub use error::{Result, ServerError};
pub use grpc::validate_map_name;
pub use spawn::{spawn, RunningServer};

/// Settings of a server.
#[derive(Debug, Clone)]
pub struct Config {
    /// Database URL, `sqlite://PATH` (created if missing).
    pub db_url: String,
    /// Time between checkpoints of changed tiles.
    pub checkpoint_interval: Duration,
    /// Largest gRPC message accepted, bytes.
    pub max_message_bytes: usize,
    /// Most uploads per group commit.
    pub max_batch: usize,
    /// Threads merging one batch (0 = one per core).
    pub merge_workers: usize,
    /// Empty the stored rasters of uploads once a checkpoint covers them (ids, poses and times
    /// stay, so idempotency holds); off by default so the log can rebuild a map.
    pub compact_upload_log: bool,
}

impl Config {
    /// Defaults with the given database URL.
    pub fn new(db_url: impl Into<String>) -> Self {
        Self {
            db_url: db_url.into(),
            checkpoint_interval: Duration::from_secs(1),
            max_message_bytes: 1 << 20,
            max_batch: 512,
            merge_workers: 0,
            compact_upload_log: false,
        }
    }
}

/// Addresses a running server listens on.
#[derive(Debug, Clone, Copy)]
pub struct BoundAddrs {
    /// gRPC.
    pub grpc: SocketAddr,
    /// HTTP.
    pub http: SocketAddr,
}

/// Runs the service on the given listeners until `shutdown` resolves, then drains: in-flight
/// requests finish, every committed upload is merged, a final checkpoint is written. `on_ready`
/// is called once recovery is done and both listeners serve.
pub async fn run(
    config: Config,
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_ready: impl FnOnce(BoundAddrs) + Send,
) -> Result<()> {
    let addrs = BoundAddrs {
        grpc: grpc_listener
            .local_addr()
            .map_err(|e| ServerError::Serve(e.to_string()))?,
        http: http_listener
            .local_addr()
            .map_err(|e| ServerError::Serve(e.to_string()))?,
    };
    let workers = if config.merge_workers == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        config.merge_workers
    };
    let store = store::Store::open(&config.db_url).await?;
    let registry = Arc::new(recovery::load_all(&store, workers).await?);
    let merged_seq = Arc::new(AtomicU64::new(store.max_seq().await?));
    let metrics = Arc::new(metrics::Metrics::default());
    let (ingest, ingest_done) = ingest::Ingest::start(
        store.clone(),
        metrics.clone(),
        merged_seq.clone(),
        ingest::IngestConfig {
            max_batch: config.max_batch.max(1),
            merge_workers: workers,
        },
    );
    let (stop_tx, stop_rx) = watch::channel(false);
    let checkpointer = tokio::spawn(checkpoint::checkpoint_loop(
        store.clone(),
        registry.clone(),
        merged_seq.clone(),
        metrics.clone(),
        config.checkpoint_interval,
        config.compact_upload_log,
        stop_rx.clone(),
    ));

    let service = grpc::MapServiceImpl {
        registry: registry.clone(),
        store: store.clone(),
        ingest: ingest.clone(),
        metrics: metrics.clone(),
    };
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<MapServiceServer<grpc::MapServiceImpl>>()
        .await;
    let reflection_builder = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(hrmap_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection_builder()
        .build_v1()
        .map_err(|e| ServerError::Serve(e.to_string()))?;
    // Older tools (grpcurl before v1 support) ask v1alpha.
    let reflection_alpha = reflection_builder()
        .build_v1alpha()
        .map_err(|e| ServerError::Serve(e.to_string()))?;
    let ready = Arc::new(AtomicBool::new(true));
    let http_state = http::HttpState {
        registry: registry.clone(),
        store: store.clone(),
        metrics: metrics.clone(),
        ready: ready.clone(),
    };

    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = shutdown_tx.send(true);
    });
    let wait_shutdown = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|v| *v).await;
    };

    let grpc_server = tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_alpha)
        .add_service(
            MapServiceServer::new(service)
                .max_decoding_message_size(config.max_message_bytes)
                .max_encoding_message_size(usize::MAX),
        )
        .serve_with_incoming_shutdown(
            // Without TCP_NODELAY, Nagle's algorithm holds small replies until the peer's
            // delayed ACK: about 40 ms per request-reply round trip.
            TcpListenerStream::new(grpc_listener).map(|stream| {
                let stream = stream?;
                stream.set_nodelay(true)?;
                Ok::<_, std::io::Error>(stream)
            }),
            wait_shutdown(shutdown_rx.clone()),
        );
    let http_server = axum::serve(http_listener, http::router(http_state))
        .with_graceful_shutdown(wait_shutdown(shutdown_rx.clone()));
    let grpc_task = tokio::spawn(grpc_server);
    let http_task = tokio::spawn(async move { http_server.await });
    tracing::info!(grpc = %addrs.grpc, http = %addrs.http, "ready");
    on_ready(addrs);

    wait_shutdown(shutdown_rx).await;
    ready.store(false, Ordering::Release);
    tracing::info!("shutting down: draining requests");
    let grpc_result = grpc_task.await;
    let _ = http_task.await;
    ingest.stop().await;
    let _ = ingest_done.await;
    let _ = stop_tx.send(true);
    let _ = checkpointer.await;
    store.close().await;
    tracing::info!("stopped");
    match grpc_result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(ServerError::Serve(e.to_string())),
        Err(e) => Err(ServerError::Serve(e.to_string())),
    }
}
