//! `hrmap-server healthcheck`: one plain HTTP/1.1 GET of a server's `/healthz` or `/readyz`,
//! for container health checks (the image has no curl). Healthy means status 200 within
//! the timeout.

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::error::{Result, ServerError};

/// Largest response read, bytes (a health answer is a line).
const MAX_RESPONSE_BYTES: usize = 64 << 10;

/// `http://HOST:PORT/PATH` split into `(host:port, /path)`.
fn split_url(url: &str) -> Result<(String, String)> {
    let rest = url.strip_prefix("http://").ok_or_else(|| {
        ServerError::InvalidArgument(format!(
            "'{url}': the health check speaks plain HTTP (http://HOST:PORT/PATH); /healthz and \
             /readyz need no credentials"
        ))
    })?;
    let (authority, path) = match rest.find('/') {
        Some(at) => (&rest[..at], &rest[at..]),
        None => (rest, "/"),
    };
    if authority.is_empty() || !authority.contains(':') {
        return Err(ServerError::InvalidArgument(format!(
            "'{url}': name the port (http://127.0.0.1:8080/readyz)"
        )));
    }
    Ok((authority.to_owned(), path.to_owned()))
}

/// GETs `url`; Ok with the body when the status is 200, the reason otherwise.
pub async fn check(url: &str, timeout: Duration) -> Result<String> {
    let (authority, path) = split_url(url)?;
    let unhealthy = |why: String| ServerError::Serve(format!("{url}: {why}"));
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(&authority)
            .await
            .map_err(|e| unhealthy(format!("cannot connect: {e}")))?;
        let request =
            format!("GET {path} HTTP/1.1\r\nHost: {authority}\r\nConnection: close\r\n\r\n");
        stream
            .write_all(request.as_bytes())
            .await
            .map_err(|e| unhealthy(format!("cannot send: {e}")))?;
        let mut response = Vec::new();
        (&mut stream)
            .take(MAX_RESPONSE_BYTES as u64)
            .read_to_end(&mut response)
            .await
            .map_err(|e| unhealthy(format!("cannot read: {e}")))?;
        Ok::<_, ServerError>(response)
    };
    let response = tokio::time::timeout(timeout, exchange)
        .await
        .map_err(|_| unhealthy(format!("no answer within {timeout:?}")))??;
    let text = String::from_utf8_lossy(&response);
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.split_whitespace().nth(1).unwrap_or("");
    if status == "200" {
        Ok(body.trim().to_owned())
    } else {
        Err(unhealthy(format!(
            "status {} {}",
            if status.is_empty() { "(none)" } else { status },
            body.trim()
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_split_and_bad_ones_are_refused() {
        assert_eq!(
            split_url("http://127.0.0.1:8080/readyz").unwrap(),
            ("127.0.0.1:8080".into(), "/readyz".into())
        );
        assert_eq!(
            split_url("http://node1:8080").unwrap(),
            ("node1:8080".into(), "/".into())
        );
        assert!(split_url("https://127.0.0.1:8080/readyz").is_err());
        assert!(split_url("http://127.0.0.1/readyz").is_err());
        assert!(split_url("127.0.0.1:8080").is_err());
    }
}
