//! The servers' CPU time during a load test: `process_cpu_seconds_total` from each server's
//! `/metrics` (plain HTTP on loopback or a private network), read before the first upload and
//! after the last answer.

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::error::{CliError, Result};

/// Longest wait for one scrape.
const SCRAPE_TIMEOUT: Duration = Duration::from_secs(10);
/// Most bytes read of one `/metrics` answer.
const MAX_ANSWER_BYTES: u64 = 4 << 20;

/// `HOST:PORT` of an `http://HOST:PORT` URL (a trailing `/` allowed), else `None`.
pub fn address(url: &str) -> Option<&str> {
    let rest = url.strip_prefix("http://")?.trim_end_matches('/');
    let (host, port) = rest.rsplit_once(':')?;
    (!host.is_empty() && !host.contains('/') && port.parse::<u16>().is_ok()).then_some(rest)
}

/// The value of `process_cpu_seconds_total` in an OpenMetrics text.
pub fn cpu_seconds_in(text: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix("process_cpu_seconds_total "))
        .and_then(|v| v.trim().parse().ok())
}

/// The CPU seconds the server at `url` (its HTTP listener) reports.
pub async fn scrape(url: &str) -> Result<f64> {
    let bad = |why: String| CliError::Config(format!("--metrics {url}: {why}"));
    let addr = address(url).ok_or_else(|| bad("expected http://HOST:PORT".into()))?;
    let answer = tokio::time::timeout(SCRAPE_TIMEOUT, async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        let mut body = Vec::new();
        stream.take(MAX_ANSWER_BYTES).read_to_end(&mut body).await?;
        Ok::<_, std::io::Error>(body)
    })
    .await
    .map_err(|_| bad(format!("no answer in {SCRAPE_TIMEOUT:?}")))?
    .map_err(|e| bad(e.to_string()))?;
    let text = String::from_utf8_lossy(&answer);
    if !text.starts_with("HTTP/1.1 200") {
        return Err(bad(format!(
            "answered {}",
            text.lines().next().unwrap_or("nothing")
        )));
    }
    cpu_seconds_in(&text).ok_or_else(|| bad("no process_cpu_seconds_total in /metrics".into()))
}

/// The summed CPU seconds of every server in `urls`.
pub async fn total(urls: &[String]) -> Result<f64> {
    let mut sum = 0.0;
    for url in urls {
        sum += scrape(url).await?;
    }
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_and_the_metric_are_read() {
        assert_eq!(address("http://127.0.0.1:8080"), Some("127.0.0.1:8080"));
        assert_eq!(address("http://localhost:80/"), Some("localhost:80"));
        for bad in [
            "127.0.0.1:80",
            "https://h:1",
            "http://h",
            "http://:1",
            "http://h:x",
        ] {
            assert_eq!(address(bad), None, "{bad}");
        }
        let text = "# TYPE process_cpu_seconds counter\nprocess_cpu_seconds_total 12.5\n";
        assert_eq!(cpu_seconds_in(text), Some(12.5));
        assert_eq!(cpu_seconds_in("hrmap_tiles 3\n"), None);
    }
}
