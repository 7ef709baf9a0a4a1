//! The accept loops of both listeners, with the bounds a public service needs: at most
//! `max_connections` open per listener (one more is accepted and closed at once), a connection
//! must bring its first request within `handshake_timeout` (a silent socket, an HTTP/2 preface
//! alone, a half-sent HTTP/1 header are closed), one with no request in flight for
//! `idle_timeout` is shut down gracefully, HTTP/2 peers are pinged and dropped when they stop
//! answering. At shutdown the listener closes, every connection is asked to finish (HTTP/2
//! GOAWAY, HTTP/1 close after the response in flight) and whatever is still open after the
//! drain timeout is closed. A TLS listener ([`crate::tls`]) completes its handshake within the
//! handshake timeout, and gives each request the client certificate it presented.
//!
//! The connections are hyper's own (HTTP/1 for axum, HTTP/2 for tonic's routes); each runs in
//! a task this loop owns, so none can outlive the drain.

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hyper::body::Incoming;
use hyper::server::conn::{http1, http2};
use hyper::service::Service;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinSet;
use tokio_rustls::TlsAcceptor;

use crate::tls::{connection_identity, PeerCertificate};

/// Bounds on the connections of one listener.
#[derive(Debug, Clone, Copy)]
pub struct ConnLimits {
    /// A connection must bring a complete first request within this time.
    pub handshake_timeout: Duration,
    /// A connection with no request in flight for this long is shut down gracefully.
    pub idle_timeout: Duration,
    /// Most connections open at once on one listener.
    pub max_connections: usize,
    /// HTTP/2: ping a peer this often; one that does not answer within the same time is
    /// dropped.
    pub http2_keepalive: Duration,
    /// HTTP/2: most requests (streams) open at once on one connection; a client opening more
    /// is refused the extra streams (REFUSED_STREAM) and retries them.
    pub max_streams_per_connection: u32,
}

/// The wire protocol of a listener.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// HTTP/1.1 (health, metrics, pictures).
    Http1,
    /// HTTP/2 with prior knowledge (gRPC).
    Http2,
}

/// Counters of one listener.
#[derive(Debug, Default)]
pub struct ConnStats {
    /// Connections open now.
    pub open: AtomicUsize,
    /// Connections refused because `max_connections` were open.
    pub refused: AtomicU64,
    /// Connections closed for bringing no request within the handshake timeout.
    pub handshake_timeouts: AtomicU64,
    /// Connections shut down after the idle timeout.
    pub idle_closed: AtomicU64,
    /// Connections still open at the end of the drain, closed.
    pub drain_closed: AtomicU64,
    /// TLS listeners: connections whose handshake failed (plaintext, an untrusted client
    /// certificate, no common protocol).
    pub tls_failures: AtomicU64,
}

/// What a connection did so far.
struct Activity {
    started: Instant,
    requests: AtomicU64,
    in_flight: AtomicUsize,
    /// Milliseconds after `started` of the last request's end.
    last_ms: AtomicU64,
}

impl Activity {
    fn new() -> Self {
        Self {
            started: Instant::now(),
            requests: AtomicU64::new(0),
            in_flight: AtomicUsize::new(0),
            last_ms: AtomicU64::new(0),
        }
    }

    fn last(&self) -> Instant {
        self.started + Duration::from_millis(self.last_ms.load(Ordering::Acquire))
    }
}

/// Ends a request's accounting when its future completes or is dropped.
struct InFlight(Arc<Activity>);

impl Drop for InFlight {
    fn drop(&mut self) {
        let ms = self.0.started.elapsed().as_millis() as u64;
        self.0.last_ms.fetch_max(ms, Ordering::AcqRel);
        self.0.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A service that records each request in the connection's [`Activity`] and gives it the
/// connection's client certificate (if any) as an extension.
struct Tracked<S> {
    inner: S,
    activity: Arc<Activity>,
    peer: PeerCertificate,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> Service<hyper::Request<Incoming>> for Tracked<S>
where
    S: tower_service::Service<hyper::Request<Incoming>, Response = hyper::Response<B>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
{
    type Response = hyper::Response<B>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn call(&self, mut req: hyper::Request<Incoming>) -> Self::Future {
        req.extensions_mut().insert(self.peer.clone());
        self.activity.requests.fetch_add(1, Ordering::AcqRel);
        self.activity.in_flight.fetch_add(1, Ordering::AcqRel);
        let guard = InFlight(self.activity.clone());
        let mut svc = self.inner.clone();
        Box::pin(async move {
            let _guard = guard;
            std::future::poll_fn(|cx| svc.poll_ready(cx)).await?;
            svc.call(req).await
        })
    }
}

/// A hyper connection that can be asked to finish.
trait Graceful: Future {
    fn shut_down(self: Pin<&mut Self>);
}

impl<I, S, B> Graceful for http1::Connection<I, S>
where
    S: Service<hyper::Request<Incoming>, Response = hyper::Response<B>>,
    S::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    I: hyper::rt::Read + hyper::rt::Write + Unpin,
    B: hyper::body::Body + 'static,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    fn shut_down(self: Pin<&mut Self>) {
        self.graceful_shutdown();
    }
}

impl<I, S, B, E> Graceful for http2::Connection<I, S, E>
where
    S: Service<hyper::Request<Incoming>, Response = hyper::Response<B>>,
    S::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    I: hyper::rt::Read + hyper::rt::Write + Unpin,
    B: hyper::body::Body + 'static,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    E: hyper::rt::bounds::Http2ServerConnExec<S::Future, B>,
{
    fn shut_down(self: Pin<&mut Self>) {
        self.graceful_shutdown();
    }
}

/// How one listener serves.
#[derive(Clone)]
pub struct ListenerConfig {
    /// Its wire protocol.
    pub protocol: Protocol,
    /// Bounds on its connections.
    pub limits: ConnLimits,
    /// How long a shutdown waits for its connections before closing them.
    pub drain_timeout: Duration,
    /// TLS (None: plaintext).
    pub tls: Option<TlsAcceptor>,
}

/// Serves `listener` until `shutdown` turns true, then drains for at most the drain timeout
/// and closes what is left. Returns once every connection is closed.
pub async fn serve<S, B>(
    listener: TcpListener,
    service: S,
    config: ListenerConfig,
    stats: Arc<ConnStats>,
    shutdown: watch::Receiver<bool>,
) where
    S: tower_service::Service<hyper::Request<Incoming>, Response = hyper::Response<B>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    S::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    B: hyper::body::Body + Send + 'static,
    B::Data: Send,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    let ListenerConfig {
        protocol,
        limits,
        drain_timeout,
        tls,
    } = config;
    let mut conns = JoinSet::new();
    let mut stop = shutdown.clone();
    loop {
        tokio::select! {
            _ = stopped(&mut stop) => break,
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
            accepted = listener.accept() => {
                let stream = match accepted {
                    Ok((stream, _peer)) => stream,
                    Err(e) => {
                        // Out of file descriptors and the like: back off instead of spinning.
                        tracing::warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                if conns.len() >= limits.max_connections {
                    stats.refused.fetch_add(1, Ordering::Relaxed);
                    drop(stream);
                    continue;
                }
                let (service, stats, shutdown) = (service.clone(), stats.clone(), shutdown.clone());
                let tls = tls.clone();
                conns.spawn(async move {
                    stats.open.fetch_add(1, Ordering::Relaxed);
                    let _open = OpenGuard(stats.clone());
                    // Without TCP_NODELAY, Nagle's algorithm holds small replies until the
                    // peer's delayed ACK: about 40 ms per request-reply round trip.
                    let _ = stream.set_nodelay(true);
                    let activity = Arc::new(Activity::new());
                    let Some(acceptor) = tls else {
                        let conn = Connection { activity, limits, stats: &stats, shutdown };
                        return conn.serve(stream, service, PeerCertificate(None), protocol).await;
                    };
                    // The handshake counts against the handshake timeout.
                    let handshake = tokio::time::timeout(limits.handshake_timeout, async {
                        if !starts_with_tls(&stream).await? {
                            stats.tls_failures.fetch_add(1, Ordering::Relaxed);
                            refuse_plaintext(stream, protocol).await;
                            return Ok(None);
                        }
                        acceptor.accept(stream).await.map(Some)
                    });
                    let stream = match handshake.await {
                        Ok(Ok(None)) => return,
                        Ok(Ok(Some(stream))) => stream,
                        Ok(Err(e)) => {
                            tracing::debug!(error = %e, ?protocol, "TLS handshake failed");
                            stats.tls_failures.fetch_add(1, Ordering::Relaxed);
                            return;
                        }
                        Err(_) => {
                            stats.handshake_timeouts.fetch_add(1, Ordering::Relaxed);
                            return;
                        }
                    };
                    let peer = connection_identity(stream.get_ref().1);
                    let conn = Connection { activity, limits, stats: &stats, shutdown };
                    conn.serve(stream, service, peer, protocol).await;
                });
            }
        }
    }
    drop(listener);
    let drained = tokio::time::timeout(drain_timeout, async {
        while conns.join_next().await.is_some() {}
    })
    .await;
    if drained.is_err() {
        tracing::warn!(
            open = conns.len(),
            ?protocol,
            "drain timeout: closing the connections still open"
        );
        stats
            .drain_closed
            .fetch_add(conns.len() as u64, Ordering::Relaxed);
        conns.shutdown().await;
    }
}

/// Whether the client's first byte opens a TLS handshake record (0x16); waits for it.
async fn starts_with_tls(stream: &tokio::net::TcpStream) -> std::io::Result<bool> {
    let mut first = [0u8; 1];
    let n = stream.peek(&mut first).await?;
    Ok(n == 1 && first[0] == 0x16)
}

/// The message a plaintext client of a TLS port is given.
const SPEAKS_TLS: &str = "this port speaks TLS: use an https:// URL";

/// Tells a plaintext client of a TLS listener what is wrong, in its own protocol, and closes:
/// HTTP/1 gets `400` with the reason; HTTP/2 gets the server preface and a GOAWAY with
/// INADEQUATE_SECURITY and the reason as its debug data.
async fn refuse_plaintext(mut stream: tokio::net::TcpStream, protocol: Protocol) {
    use tokio::io::AsyncWriteExt;
    let reply = match protocol {
        Protocol::Http1 => format!(
            "HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain\r\nConnection: close\r\n\
             Content-Length: {}\r\n\r\n{SPEAKS_TLS}\n",
            SPEAKS_TLS.len() + 1
        )
        .into_bytes(),
        Protocol::Http2 => {
            // An empty SETTINGS frame (the server preface), then GOAWAY: last stream 0,
            // error INADEQUATE_SECURITY (0xc), debug data.
            let mut frames = vec![0, 0, 0, 0x4, 0, 0, 0, 0, 0];
            let len = 8 + SPEAKS_TLS.len();
            frames.extend_from_slice(&(len as u32).to_be_bytes()[1..]);
            frames.extend_from_slice(&[0x7, 0, 0, 0, 0, 0]);
            frames.extend_from_slice(&0u32.to_be_bytes());
            frames.extend_from_slice(&0xcu32.to_be_bytes());
            frames.extend_from_slice(SPEAKS_TLS.as_bytes());
            frames
        }
    };
    let _ = stream.write_all(&reply).await;
    let _ = stream.shutdown().await;
    // Closing with the client's bytes unread would reset the connection and could discard the
    // reply before the client reads it: read until the client closes (bounded by the
    // handshake timeout around this).
    let mut sink = [0u8; 4096];
    while matches!(
        tokio::io::AsyncReadExt::read(&mut stream, &mut sink).await,
        Ok(n) if n > 0
    ) {}
}

/// Resolves once `rx` reads true (the borrow of the value ends inside, so callers stay `Send`).
pub async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|stop| *stop).await;
}

/// Decrements the open count when a connection task ends, however it ends.
struct OpenGuard(Arc<ConnStats>);

impl Drop for OpenGuard {
    fn drop(&mut self) {
        self.0.open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// One accepted connection (after its TLS handshake, if any) and what watches it.
struct Connection<'a> {
    activity: Arc<Activity>,
    limits: ConnLimits,
    stats: &'a ConnStats,
    shutdown: watch::Receiver<bool>,
}

impl Connection<'_> {
    /// Serves `io` with hyper's HTTP/1 or HTTP/2 until it closes or is closed.
    async fn serve<I, S, B>(self, io: I, service: S, peer: PeerCertificate, protocol: Protocol)
    where
        I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
        S: tower_service::Service<hyper::Request<Incoming>, Response = hyper::Response<B>>
            + Clone
            + Send
            + 'static,
        S::Future: Send + 'static,
        S::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
        B: hyper::body::Body + Send + 'static,
        B::Data: Send,
        B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    {
        let svc = Tracked {
            inner: service,
            activity: self.activity.clone(),
            peer,
        };
        let io = TokioIo::new(io);
        let limits = self.limits;
        match protocol {
            Protocol::Http1 => {
                let conn = http1::Builder::new()
                    .timer(TokioTimer::new())
                    .header_read_timeout(limits.handshake_timeout)
                    .serve_connection(io, svc);
                watch_connection(conn, &self.activity, limits, self.stats, self.shutdown).await;
            }
            Protocol::Http2 => {
                let conn = http2::Builder::new(TokioExecutor::new())
                    .timer(TokioTimer::new())
                    .keep_alive_interval(limits.http2_keepalive)
                    .keep_alive_timeout(limits.http2_keepalive)
                    .max_concurrent_streams(limits.max_streams_per_connection)
                    .serve_connection(io, svc);
                watch_connection(conn, &self.activity, limits, self.stats, self.shutdown).await;
            }
        }
    }
}

/// Drives one connection to its end while enforcing the handshake and idle timeouts and the
/// shutdown request. Returning drops (closes) the connection.
async fn watch_connection<C: Graceful>(
    conn: C,
    activity: &Activity,
    limits: ConnLimits,
    stats: &ConnStats,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut conn = std::pin::pin!(conn);
    // At shutdown the connection has until the drain timeout (enforced by `serve`).
    let mut draining = false;
    // Since when an idle connection was asked to finish.
    let mut idle_closing: Option<Instant> = None;
    loop {
        let no_request = activity.requests.load(Ordering::Acquire) == 0;
        let deadline = if draining {
            // Only a connection that never brought a request keeps its handshake deadline.
            no_request.then_some(activity.started + limits.handshake_timeout)
        } else if let Some(since) = idle_closing {
            // A peer that ignores the request to finish is dropped after the handshake time.
            Some(since + limits.handshake_timeout)
        } else if no_request {
            Some(activity.started + limits.handshake_timeout)
        } else if activity.in_flight.load(Ordering::Acquire) == 0 {
            Some(activity.last() + limits.idle_timeout)
        } else {
            Some(Instant::now() + limits.idle_timeout)
        };
        let wake = deadline.unwrap_or_else(Instant::now);
        tokio::select! {
            _ = conn.as_mut() => return,
            _ = stopped(&mut shutdown), if !draining => {
                if idle_closing.is_none() {
                    conn.as_mut().shut_down();
                }
                draining = true;
            }
            _ = tokio::time::sleep_until(wake.into()), if deadline.is_some() => {
                let now = Instant::now();
                if idle_closing.is_some() && !draining {
                    return;
                }
                if activity.requests.load(Ordering::Acquire) == 0 {
                    if now >= activity.started + limits.handshake_timeout {
                        stats.handshake_timeouts.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                } else if activity.in_flight.load(Ordering::Acquire) == 0
                    && now >= activity.last() + limits.idle_timeout
                {
                    stats.idle_closed.fetch_add(1, Ordering::Relaxed);
                    conn.as_mut().shut_down();
                    idle_closing = Some(now);
                }
            }
        }
    }
}
