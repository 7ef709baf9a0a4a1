//! A server running as a task of the caller's runtime, on loopback port 0: what tests, benches
//! and embedding applications use instead of repeating the listener and shutdown plumbing.

use std::net::SocketAddr;

use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use crate::{run, Config, Result, ServerError};

/// A running in-process server.
pub struct RunningServer {
    /// gRPC address.
    pub grpc: SocketAddr,
    /// HTTP address.
    pub http: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<()>>,
}

impl RunningServer {
    /// The gRPC URL, `http://ADDR`.
    pub fn url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// Shuts down cleanly (drain, final checkpoint) and returns how the server ended.
    pub async fn stop(mut self) -> Result<()> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        (&mut self.task)
            .await
            .map_err(|e| ServerError::Serve(e.to_string()))?
    }

    /// Ends the server at once, without draining or a final checkpoint (like a crash of the
    /// process, minus the operating system's part).
    pub fn abort(self) {
        self.task.abort();
    }
}

/// Starts a server with `config` on `127.0.0.1:0` for both listeners and waits until it
/// serves (recovery included).
pub async fn spawn(config: Config) -> Result<RunningServer> {
    let bind = || tokio::net::TcpListener::bind("127.0.0.1:0");
    let io = |e: std::io::Error| ServerError::Serve(e.to_string());
    let (grpc, http) = (bind().await.map_err(io)?, bind().await.map_err(io)?);
    let (grpc_addr, http_addr) = (
        grpc.local_addr().map_err(io)?,
        http.local_addr().map_err(io)?,
    );
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let (ready_tx, ready_rx) = oneshot::channel();
    let mut task = tokio::spawn(run(
        config,
        grpc,
        http,
        async move {
            let _ = stop_rx.await;
        },
        move |_| {
            let _ = ready_tx.send(());
        },
    ));
    tokio::select! {
        ready = ready_rx => {
            if ready.is_err() {
                // `run` returned before it was ready: report why.
                return Err(task.await.map_err(|e| ServerError::Serve(e.to_string()))?.err()
                    .unwrap_or_else(|| ServerError::Serve("server stopped before it was ready".into())));
            }
        }
        ended = &mut task => {
            return Err(ended.map_err(|e| ServerError::Serve(e.to_string()))?.err()
                .unwrap_or_else(|| ServerError::Serve("server stopped before it was ready".into())));
        }
    }
    Ok(RunningServer {
        grpc: grpc_addr,
        http: http_addr,
        stop: Some(stop_tx),
        task,
    })
}
