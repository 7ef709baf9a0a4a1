//! Connecting to a server with the credentials the `hrmap` command line was given: every
//! command, replay and load test connects through [`connect`], which sends the token set once
//! by [`set_token`] (`--token` or `HRMAP_TOKEN`).

use std::sync::OnceLock;

use hrmap_client::MapConnection;

use crate::error::Result;

static TOKEN: OnceLock<String> = OnceLock::new();

/// Sets the token every later connection sends (the first call wins).
pub fn set_token(token: String) {
    let _ = TOKEN.set(token);
}

/// Connects to `url`, with the token when one is set.
pub async fn connect(url: &str) -> Result<MapConnection> {
    let conn = MapConnection::connect(url).await?;
    Ok(match TOKEN.get() {
        Some(t) => conn.with_token(t)?,
        None => conn,
    })
}
