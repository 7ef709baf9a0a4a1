//! How a vehicle reaches a server beyond its URL: the CA certificate that signed the server's
//! (an `https://` URL), the vehicle's own certificate and key (servers with `--auth mtls`),
//! and a bearer token (servers with `--auth tokens`).

use std::path::Path;

use crate::error::{ClientError, Result};

/// Credentials and trust for a connection ([`crate::MapConnection::builder`]).
#[derive(Clone, Default)]
pub struct ConnectOptions {
    /// Sent with every call as `authorization: Bearer <token>`.
    pub token: Option<String>,
    /// PEM CA certificate(s) the server's certificate must chain to; needed for `https://`.
    pub ca_cert_pem: Option<Vec<u8>>,
    /// PEM certificate chain and private key presented to servers that ask for one.
    pub client_identity_pem: Option<(Vec<u8>, Vec<u8>)>,
}

impl std::fmt::Debug for ConnectOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the secrets.
        f.debug_struct("ConnectOptions")
            .field("token", &self.token.as_ref().map(|_| "..."))
            .field("ca_cert_pem", &self.ca_cert_pem.as_ref().map(Vec::len))
            .field("client_identity", &self.client_identity_pem.is_some())
            .finish()
    }
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| ClientError::Io {
        path: path.display().to_string(),
        source,
    })
}

impl ConnectOptions {
    /// Reads the PEM files: `ca_cert`, and `client_cert` with `client_key` (both or neither).
    pub fn from_files(
        ca_cert: Option<&Path>,
        client_cert: Option<&Path>,
        client_key: Option<&Path>,
    ) -> Result<Self> {
        let client_identity_pem = match (client_cert, client_key) {
            (Some(c), Some(k)) => Some((read(c)?, read(k)?)),
            (None, None) => None,
            _ => {
                return Err(ClientError::Config(
                    "a client certificate needs its key: give both --client-cert and \
                     --client-key"
                        .into(),
                ))
            }
        };
        Ok(Self {
            token: None,
            ca_cert_pem: ca_cert.map(read).transpose()?,
            client_identity_pem,
        })
    }

    /// Whether it holds TLS settings (so the URL must be `https://`).
    pub fn has_tls(&self) -> bool {
        self.ca_cert_pem.is_some() || self.client_identity_pem.is_some()
    }

    /// tonic's TLS settings for `url`: `https://` needs a CA certificate; plaintext
    /// `http://` takes no TLS settings.
    pub(crate) fn tls_config(
        &self,
        url: &str,
    ) -> Result<Option<tonic::transport::ClientTlsConfig>> {
        use tonic::transport::{Certificate, ClientTlsConfig, Identity};
        let https = url.starts_with("https://");
        if !https {
            if self.has_tls() {
                return Err(ClientError::Config(format!(
                    "TLS settings (a CA or client certificate) given for the plaintext URL {url}; \
                     use https://"
                )));
            }
            return Ok(None);
        }
        let ca = self.ca_cert_pem.as_ref().ok_or_else(|| {
            ClientError::Config(format!(
                "{url} is TLS: give the CA certificate that signed the server's (--ca-cert)"
            ))
        })?;
        let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
        if let Some((cert, key)) = &self.client_identity_pem {
            tls = tls.identity(Identity::from_pem(cert, key));
        }
        Ok(Some(tls))
    }
}
