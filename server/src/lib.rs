//! The HRMap map service: vehicles upload local rasters with poses over gRPC; every upload is
//! committed to the database (group commit), merged into a tiled global map with the policy's
//! S+/S- update in commit order, and acknowledged; tiles are served back by pose or by list.
//!
//! [`serve`] binds the configured addresses and runs; [`run`] takes its listeners from the
//! caller, so tests bind port 0 and drive a real server. Both check the whole [`Config`] and
//! take the single-server lock first; the `hrmap-server` binary parses its settings into a
//! [`Config`] and calls [`serve`].

pub mod auth;
mod catalog;
mod checkpoint;
pub mod cluster;
pub mod compact_admission;
pub mod config;
mod deadline;
pub mod error;
mod fatal;
mod grpc;
pub mod healthcheck;
pub mod host_memory;
mod http;
mod import;
mod ingest;
pub mod limits;
pub mod listener;
mod merge;
pub mod metrics;
mod picture;
mod probe;
mod recovery;
mod residency;
mod spawn;
mod state;
pub mod store;
pub mod tls;
mod vectors_http;
mod viewer;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use hrmap_proto::v1::map_service_server::MapServiceServer;
use tokio::net::TcpListener;
use tokio::sync::watch;

pub use config::Config;
pub use error::{Result, ServerError};
pub use grpc::validate_map_name;
pub use ingest::OVERLOAD_RETRY_AFTER_MS;
pub use spawn::{spawn, RunningServer};

/// Addresses a running server listens on.
#[derive(Debug, Clone, Copy)]
pub struct BoundAddrs {
    /// gRPC.
    pub grpc: SocketAddr,
    /// HTTP.
    pub http: SocketAddr,
}

impl BoundAddrs {
    /// The addresses `grpc` and `http` are bound to.
    fn of(grpc: &TcpListener, http: &TcpListener) -> Result<Self> {
        let addr = |l: &TcpListener| {
            l.local_addr()
                .map_err(|e| ServerError::Serve(e.to_string()))
        };
        Ok(Self {
            grpc: addr(grpc)?,
            http: addr(http)?,
        })
    }
}

/// Runs the service on the given listeners until `shutdown` resolves, then drains: the
/// listeners close, requests in flight get up to `drain_timeout` to finish, every connection
/// still open is closed, every committed upload is merged and a final checkpoint is written.
/// `on_ready` is called once recovery is done and both listeners serve.
///
/// Returns an error without a final checkpoint on a fatal condition: a commit whose outcome is
/// unknown on SQLite (or not resolved on PostgreSQL within 60 s), or a pipeline task that died
/// (the map in memory may then differ from the one on disk; a restart replays the disk).
pub async fn run(
    config: Config,
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_ready: impl FnOnce(BoundAddrs) + Send,
) -> Result<()> {
    let addrs = BoundAddrs::of(&grpc_listener, &http_listener)?;
    let (checked, lock) = check_and_lock(&config, &[addrs.grpc, addrs.http]).await?;
    run_checked(
        checked,
        lock,
        (grpc_listener, http_listener),
        addrs,
        shutdown,
        on_ready,
    )
    .await
}

/// [`run`] on listeners bound to the configured addresses (`config.grpc`, `config.http`),
/// once the configuration is checked and the database is this server's.
pub async fn serve(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_ready: impl FnOnce(BoundAddrs) + Send,
) -> Result<()> {
    let (checked, lock) = check_and_lock(&config, &[config.grpc, config.http]).await?;
    let bind = |addr: SocketAddr, what: &'static str| async move {
        TcpListener::bind(addr)
            .await
            .map_err(|e| ServerError::Serve(format!("binding {what} address {addr}: {e}")))
    };
    let grpc_listener = bind(config.grpc, "gRPC").await?;
    let http_listener = bind(config.http, "HTTP").await?;
    let addrs = BoundAddrs::of(&grpc_listener, &http_listener)?;
    run_checked(
        checked,
        lock,
        (grpc_listener, http_listener),
        addrs,
        shutdown,
        on_ready,
    )
    .await
}

/// Every check of the configuration, then one server per database: the SQLite file's lock
/// (held until the returned guard drops), or, on PostgreSQL, no other server's connections
/// (cluster nodes: no single server, and no other node with the same id).
async fn check_and_lock(
    config: &Config,
    listeners: &[SocketAddr],
) -> Result<(config::Checked, Option<store::NodeLock>)> {
    let checked = config.check(listeners)?;
    let lock = match &checked.cluster {
        None => store::lock_single_node(&checked.db_url).await?,
        Some(c) => {
            store::check_cluster_node(&checked.db_url, &c.node_id).await?;
            None
        }
    };
    Ok((checked, lock))
}

async fn run_checked(
    config: config::Checked,
    _lock: Option<store::NodeLock>,
    (grpc_listener, http_listener): (TcpListener, TcpListener),
    addrs: BoundAddrs,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_ready: impl FnOnce(BoundAddrs) + Send,
) -> Result<()> {
    let workers = if config.merge_workers == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        config.merge_workers
    };
    let node_id = config.cluster.as_ref().map(|c| c.node_id.as_str());
    // Before anything is opened: a bad certificate file stops the start with its name.
    let acceptors = config.tls.as_ref().map(tls::acceptors).transpose()?;
    let store = store::Store::open_as(&config.db_url, config.disk_reserve_bytes, node_id).await?;
    let max_tiles = residency::max_tiles(config.tile_memory_mb);
    tracing::info!(
        tile_memory_mb = config.tile_memory_mb,
        max_tiles,
        "tile memory bound"
    );
    let registry = Arc::new(match &config.cluster {
        // Maps only: a node loads the tiles of the partitions it takes.
        Some(_) => {
            let registry = state::Registry::default();
            cluster::maps::refresh(&store, &registry).await?;
            registry
        }
        None => recovery::load_all(&store, workers, max_tiles).await?,
    });
    let merged_seq = Arc::new(AtomicU64::new(store.max_seq().await?));
    let metrics = Arc::new(metrics::Metrics::default());
    let fatal = fatal::Fatal::default();
    let (stop_tx, stop_rx) = watch::channel(false);
    let acks = match &config.cluster {
        Some(c) => {
            store.reset_node(&c.node_id).await?;
            Some(cluster::acks::Acks::start(store.clone(), stop_rx.clone()))
        }
        None => None,
    };
    let (ingest, ingest_done) = ingest::Ingest::start(
        store.clone(),
        registry.clone(),
        metrics.clone(),
        merged_seq.clone(),
        ingest::IngestConfig {
            max_batch: config.max_batch,
            max_queued: config.max_queued_uploads,
            merge_workers: workers,
            max_tiles,
            max_decoded_bytes: residency::max_decoded_bytes(config.tile_memory_mb),
            cluster: acks.is_some(),
        },
        fatal.clone(),
        acks.clone(),
    );
    let (cluster_stop_tx, cluster_stop_rx) = watch::channel(false);
    let checkpointer = match &config.cluster {
        Some(c) => {
            let acks = acks.clone().expect("a cluster node has acknowledgements");
            let (held_tx, held_rx) = watch::channel(cluster::leases::Held::default());
            let lease_rows = cluster::leases::LeaseRows::default();
            let leases = tokio::spawn(cluster::leases::lease_loop(
                store.clone(),
                c.clone(),
                addrs.http.to_string(),
                held_tx,
                lease_rows.clone(),
                cluster_stop_rx.clone(),
            ));
            let applier = cluster::applier::Applier {
                store: store.clone(),
                registry: registry.clone(),
                metrics: metrics.clone(),
                config: c.clone(),
                workers,
                checkpoint_interval: config.checkpoint_interval,
                cursor: Arc::new(AtomicU64::new(0)),
                lease_rows,
                acks,
                max_tiles,
            };
            let applier = tokio::spawn(applier.run(held_rx, cluster_stop_rx.clone()));
            tokio::spawn(async move {
                let _ = leases.await;
                let _ = applier.await;
            })
        }
        None => tokio::spawn(checkpoint::checkpoint_loop(
            store.clone(),
            registry.clone(),
            merged_seq.clone(),
            metrics.clone(),
            checkpoint::CheckpointConfig {
                interval: config.checkpoint_interval,
                uploads: config.checkpoint_uploads,
                max_interval: config.checkpoint_max_interval,
                compact: config.compact_upload_log,
            },
            fatal.clone(),
            stop_rx.clone(),
        )),
    };
    let prober = tokio::spawn(probe::probe_loop(store.clone(), stop_rx.clone()));

    let authenticator = Arc::new(auth::Authenticator::new(config.auth, store.clone()));
    let service = grpc::MapServiceImpl {
        registry: registry.clone(),
        store: store.clone(),
        ingest: ingest.clone(),
        metrics: metrics.clone(),
        max_maps: config.max_maps,
        create_lock: tokio::sync::Mutex::new(()),
        uploads_in_flight: tokio::sync::Semaphore::new(config.max_inflight_uploads),
        max_inflight_uploads: config.max_inflight_uploads,
        cluster: config.cluster.is_some(),
        auth: authenticator.clone(),
        limits: limits::VehicleLimits::new(config.limits),
        compact_pool: compact_admission::DecodePool::new(config.compact_decode_workers),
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
        cluster: config.cluster.clone(),
        auth: authenticator,
    };

    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = shutdown_tx.send(true);
    });
    let routes = tonic::service::Routes::new(health_service)
        .add_service(reflection)
        .add_service(reflection_alpha)
        .add_service(
            MapServiceServer::new(service)
                .max_decoding_message_size(config.max_message_bytes)
                .max_encoding_message_size(usize::MAX),
        )
        .prepare();
    let routes = deadline::Deadline::new(routes, config.request_timeout, metrics.clone());
    let listener_config =
        |protocol, tls: Option<&tokio_rustls::TlsAcceptor>| listener::ListenerConfig {
            protocol,
            limits: config.connections,
            drain_timeout: config.drain_timeout,
            tls: tls.cloned(),
        };
    let grpc_task = tokio::spawn(listener::serve(
        grpc_listener,
        routes,
        listener_config(
            listener::Protocol::Http2,
            acceptors.as_ref().map(|a| &a.grpc),
        ),
        metrics.grpc_connections.clone(),
        shutdown_rx.clone(),
    ));
    let http_task = tokio::spawn(listener::serve(
        http_listener,
        http::router(http_state),
        listener_config(
            listener::Protocol::Http1,
            acceptors.as_ref().map(|a| &a.http),
        ),
        metrics.http_connections.clone(),
        shutdown_rx.clone(),
    ));
    tracing::info!(grpc = %addrs.grpc, http = %addrs.http, "ready");
    on_ready(addrs);

    // The listeners start draining on the same signal.
    let mut wait_shutdown = shutdown_rx;
    let failure = tokio::select! {
        _ = listener::stopped(&mut wait_shutdown) => None,
        reason = fatal.wait() => Some(reason),
    };
    ready.store(false, Ordering::Release);
    if let Some(reason) = failure {
        // No drain and no checkpoint: the map in memory may lack a batch that is on disk.
        let _ = stop_tx.send(true);
        let _ = cluster_stop_tx.send(true);
        grpc_task.abort();
        http_task.abort();
        let _ = checkpointer.await;
        return Err(ServerError::Fatal(reason));
    }
    tracing::info!(
        drain_timeout_s = config.drain_timeout.as_secs_f64(),
        "shutting down: draining requests"
    );
    let (grpc_result, http_result) = tokio::join!(grpc_task, http_task);
    ingest.stop().await;
    // A cluster node's acknowledgements still wait for the owners (the poller runs on).
    let _ = ingest_done.await;
    let _ = cluster_stop_tx.send(true);
    let _ = stop_tx.send(true);
    let _ = checkpointer.await;
    let _ = prober.await;
    store.close().await;
    tracing::info!("stopped");
    grpc_result
        .and(http_result)
        .map_err(|e| ServerError::Serve(e.to_string()))
}
