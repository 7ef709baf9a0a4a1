//! What the workspace's tests share, in one crate instead of files included by path: a fresh
//! database per test on either backend ([`TestDb`], [`both_backends!`]), a PostgreSQL server
//! of a test's own to kill ([`PgCluster`]), a small tmpfs to fill ([`Tmpfs`]), free loopback
//! ports, a connection with a fresh map ([`connect_with_map`]), and one HTTP client ([`http`],
//! on `ureq`). The process-level helpers of the
//! end-to-end tests (starting `hrmap-server`, running `hrmap`) are the `hrmap-e2e` package's.

mod client;
pub mod http;
mod pgcluster;
pub mod testdb;
mod tmpfs;

pub use client::connect_with_map;
pub use pgcluster::PgCluster;
pub use testdb::TestDb;
pub use tmpfs::Tmpfs;

/// A loopback port nothing listens on now (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}
