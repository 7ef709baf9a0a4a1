//! Connecting to a server with the credentials the `hrmap` command line was given: every
//! command, replay and load test connects through [`connect`], which uses the options set
//! once by [`set_options`] (`--token`/`HRMAP_TOKEN`, `--ca-cert`, `--client-cert`,
//! `--client-key`).

use std::sync::OnceLock;

use hrmap_client::connection::ConnectOptions;
use hrmap_client::MapConnection;

use crate::error::Result;

static OPTIONS: OnceLock<ConnectOptions> = OnceLock::new();

/// Sets the options every later connection uses (the first call wins).
pub fn set_options(options: ConnectOptions) {
    let _ = OPTIONS.set(options);
}

/// The options set, or none.
pub fn options() -> ConnectOptions {
    OPTIONS.get().cloned().unwrap_or_default()
}

/// Connects to `url` with the options set.
pub async fn connect(url: &str) -> Result<MapConnection> {
    Ok(MapConnection::builder(url)
        .options(options())
        .connect()
        .await?)
}
