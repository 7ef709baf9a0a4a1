//! The one way to connect: [`MapConnection::builder`] takes the URL, then TLS, a token and
//! whether to connect now or on first use.

use std::path::Path;

use super::MapConnection;
use crate::error::Result;
use crate::tls::ConnectOptions;

/// How to reach a server ([`MapConnection::builder`]).
#[derive(Debug, Clone)]
#[must_use = "a builder connects only with .connect() or .lazy()"]
pub struct Connector {
    url: String,
    options: ConnectOptions,
}

impl MapConnection {
    /// Starts a connection to `url`: `http://HOST:PORT`, or `https://HOST:PORT` for TLS (with
    /// [`Connector::ca_cert_pem`] or [`Connector::tls_files`]).
    ///
    /// ```no_run
    /// # async fn demo() -> hrmap_client::Result<()> {
    /// use hrmap_client::MapConnection;
    /// let plain = MapConnection::builder("http://127.0.0.1:50051").connect().await?;
    /// let secure = MapConnection::builder("https://maps.example:50051")
    ///     .tls_files(Some("ca.crt".as_ref()), Some("car-7.crt".as_ref()), Some("car-7.key".as_ref()))?
    ///     .token("hrmap_1_...")
    ///     .lazy()?; // connects on first use, and again after failures
    /// # Ok(()) }
    /// ```
    pub fn builder(url: &str) -> Connector {
        Connector {
            url: url.to_owned(),
            options: ConnectOptions::default(),
        }
    }
}

impl Connector {
    /// Every setting at once (what a tool read from its flags).
    pub fn options(mut self, options: ConnectOptions) -> Self {
        self.options = options;
        self
    }

    /// Sends `token` (from `hrmap-server token create`) with every call, as
    /// `authorization: Bearer <token>` (servers with `--auth tokens`).
    pub fn token(mut self, token: impl Into<String>) -> Self {
        self.options.token = Some(token.into());
        self
    }

    /// The PEM CA certificate(s) the server's certificate must chain to (`https://`).
    pub fn ca_cert_pem(mut self, pem: impl Into<Vec<u8>>) -> Self {
        self.options.ca_cert_pem = Some(pem.into());
        self
    }

    /// The PEM certificate chain and key this vehicle presents (servers with `--auth mtls`).
    pub fn client_identity_pem(
        mut self,
        cert: impl Into<Vec<u8>>,
        key: impl Into<Vec<u8>>,
    ) -> Self {
        self.options.client_identity_pem = Some((cert.into(), key.into()));
        self
    }

    /// Reads the CA certificate and the client certificate and key (both or neither) from PEM
    /// files; the token, if set, is kept.
    pub fn tls_files(
        mut self,
        ca_cert: Option<&Path>,
        client_cert: Option<&Path>,
        client_key: Option<&Path>,
    ) -> Result<Self> {
        let token = self.options.token.take();
        self.options = ConnectOptions::from_files(ca_cert, client_cert, client_key)?;
        self.options.token = token;
        Ok(self)
    }

    /// Connects now: fails when the server cannot be reached.
    pub async fn connect(self) -> Result<MapConnection> {
        MapConnection::connect_eager(&self.url, &self.options).await
    }

    /// A connection made on first use and remade after failures, for vehicles that start
    /// while the server is unreachable (calls fail as unavailable until it answers). Fails
    /// only on a bad URL or bad TLS settings.
    pub fn lazy(self) -> Result<MapConnection> {
        MapConnection::connect_lazy(&self.url, &self.options)
    }
}
