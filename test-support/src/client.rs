//! The start most tests share: a connection to a server and a fresh map on it.

use hrmap_client::MapConnection;
use hrmap_core::Policy;

/// A connection to the server at `url` with the map `name` just created on it under `policy`
/// (panics when either fails: the test cannot go on).
pub async fn connect_with_map(url: &str, name: &str, policy: &Policy) -> MapConnection {
    let mut conn = MapConnection::builder(url)
        .connect()
        .await
        .unwrap_or_else(|e| panic!("connecting to {url}: {e}"));
    conn.admin()
        .create_map(name, policy)
        .await
        .unwrap_or_else(|e| panic!("creating map {name}: {e}"));
    conn
}
