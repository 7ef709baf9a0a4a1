//! Request deadlines on the gRPC routes: a call gets at most `--request-timeout-s`, or less
//! when the client sent a shorter `grpc-timeout`; past it the call is dropped and answered
//! `DEADLINE_EXCEEDED`.
//!
//! Dropping an upload's call does not undo a commit already under way: an upload that times
//! out may be stored, and a retry with the same `upload_id` is then answered as a duplicate.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use axum::http;

use crate::metrics::Metrics;

/// The gRPC routes with a deadline on every call.
#[derive(Clone)]
pub struct Deadline<S> {
    inner: S,
    max: Duration,
    metrics: Arc<Metrics>,
}

impl<S> Deadline<S> {
    /// `inner` with calls bounded by `max` (and the client's `grpc-timeout`).
    pub fn new(inner: S, max: Duration, metrics: Arc<Metrics>) -> Self {
        Self {
            inner,
            max,
            metrics,
        }
    }
}

/// The `grpc-timeout` header (gRPC over HTTP/2: at most 8 digits and a unit H, M, S, m, u or
/// n), or None when it is absent or malformed.
pub fn grpc_timeout(headers: &http::HeaderMap) -> Option<Duration> {
    let value = headers.get("grpc-timeout")?.to_str().ok()?;
    if value.len() < 2 || value.len() > 9 {
        return None;
    }
    let (digits, unit) = value.split_at(value.len() - 1);
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> tower_service::Service<http::Request<B>> for Deadline<S>
where
    S: tower_service::Service<
            http::Request<B>,
            Response = http::Response<tonic::body::Body>,
            Error = std::convert::Infallible,
        > + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = std::convert::Infallible;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn poll_ready(
        &mut self,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let limit = grpc_timeout(req.headers()).map_or(self.max, |t| t.min(self.max));
        let call = self.inner.call(req);
        let metrics = self.metrics.clone();
        Box::pin(async move {
            match tokio::time::timeout(limit, call).await {
                Ok(reply) => reply,
                Err(_) => {
                    metrics.error(tonic::Code::DeadlineExceeded);
                    Ok(tonic::Status::deadline_exceeded(format!(
                        "no reply within {} ms (the call's deadline: the server's \
                         --request-timeout-s or the client's grpc-timeout)",
                        limit.as_millis()
                    ))
                    .into_http())
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(v: &str) -> http::HeaderMap {
        let mut h = http::HeaderMap::new();
        h.insert("grpc-timeout", v.parse().unwrap());
        h
    }

    #[test]
    fn grpc_timeout_parses_every_unit_and_refuses_the_rest() {
        for (v, d) in [
            ("1H", Duration::from_secs(3600)),
            ("2M", Duration::from_secs(120)),
            ("3S", Duration::from_secs(3)),
            ("250m", Duration::from_millis(250)),
            ("7u", Duration::from_micros(7)),
            ("99999999n", Duration::from_nanos(99_999_999)),
        ] {
            assert_eq!(grpc_timeout(&header(v)), Some(d), "{v}");
        }
        for bad in ["", "S", "1", "123456789S", "1s", "-1S", "1.5S", "+1S"] {
            let h = if bad.is_empty() {
                http::HeaderMap::new()
            } else {
                header(bad)
            };
            assert_eq!(grpc_timeout(&h), None, "{bad:?}");
        }
    }

    /// Answers after `delay` with an empty 200.
    #[derive(Clone)]
    struct Slow {
        delay: Duration,
    }

    impl tower_service::Service<http::Request<()>> for Slow {
        type Response = http::Response<tonic::body::Body>;
        type Error = std::convert::Infallible;
        type Future = BoxFuture<Result<Self::Response, Self::Error>>;

        fn poll_ready(
            &mut self,
            _: &mut std::task::Context<'_>,
        ) -> std::task::Poll<Result<(), Self::Error>> {
            std::task::Poll::Ready(Ok(()))
        }

        fn call(&mut self, _: http::Request<()>) -> Self::Future {
            let delay = self.delay;
            Box::pin(async move {
                tokio::time::sleep(delay).await;
                Ok(http::Response::new(tonic::body::Body::empty()))
            })
        }
    }

    /// The grpc-status of a reply (None: the inner service's own answer).
    async fn status_of(max: Duration, header: Option<&str>, delay: Duration) -> Option<String> {
        use tower_service::Service;
        let mut svc = Deadline::new(Slow { delay }, max, Arc::new(Metrics::default()));
        let mut req = http::Request::new(());
        if let Some(h) = header {
            req.headers_mut().insert("grpc-timeout", h.parse().unwrap());
        }
        let reply = svc.call(req).await.unwrap();
        reply
            .headers()
            .get("grpc-status")
            .map(|v| v.to_str().unwrap().to_owned())
    }

    #[tokio::test]
    async fn the_shorter_of_the_server_bound_and_the_client_header_applies() {
        let (ms, s) = (Duration::from_millis, Duration::from_secs);
        let deadline = Some("4".to_owned()); // DEADLINE_EXCEEDED
                                             // The client's shorter header wins over the server's bound.
        assert_eq!(status_of(s(30), Some("20m"), ms(200)).await, deadline);
        // The server's bound wins over a longer header, and applies without one.
        assert_eq!(status_of(ms(20), Some("5S"), ms(200)).await, deadline);
        assert_eq!(status_of(ms(20), None, ms(200)).await, deadline);
        // A call within both is the inner service's own answer; a malformed header is ignored.
        assert_eq!(status_of(s(30), Some("5S"), ms(200)).await, None);
        assert_eq!(status_of(s(30), Some("soon"), ms(200)).await, None);
    }
}
