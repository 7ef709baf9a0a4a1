//! TLS on both listeners (`--tls-cert`, `--tls-key`, PEM files) with rustls, and client
//! certificates (`--client-ca`, for `--auth mtls`).
//!
//! The gRPC listener offers ALPN `h2`, the HTTP listener `http/1.1`. With a client CA, a
//! client may present a certificate; one that does not chain to the CA (or is expired) fails
//! the handshake. One that does is the caller's identity ([`PeerIdentity`]): its subject's
//! common name (CN) and organizational unit (OU). Clients without a certificate still
//! complete the handshake, so `/healthz` stays open and a call that needs an identity is
//! answered `UNAUTHENTICATED` with the reason instead of a broken connection.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls;
use tokio_rustls::TlsAcceptor;

use crate::error::{Result, ServerError};

/// The certificate files of `--tls-cert`, `--tls-key` and `--client-ca`.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// The server's certificate chain (PEM, leaf first).
    pub cert: PathBuf,
    /// Its private key (PEM: PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// CA certificates (PEM) that client certificates must chain to (None: no client
    /// certificates are asked for).
    pub client_ca: Option<PathBuf>,
}

/// The acceptors of the two listeners.
#[derive(Clone)]
pub struct Acceptors {
    /// gRPC (ALPN h2).
    pub grpc: TlsAcceptor,
    /// HTTP (ALPN http/1.1).
    pub http: TlsAcceptor,
}

impl std::fmt::Debug for Acceptors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Acceptors")
    }
}

/// The identity of a client certificate that chained to `--client-ca`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PeerIdentity {
    /// The subject's common name (CN), when it has one.
    pub common_name: Option<String>,
    /// The subject's organizational unit (OU), when it has one.
    pub organizational_unit: Option<String>,
}

/// What a connection's TLS handshake established about its client, put into the extensions
/// of every request on it.
#[derive(Debug, Clone, Default)]
pub struct PeerCertificate(pub Option<Arc<PeerIdentity>>);

fn tls_error(path: &Path, what: &str, e: impl std::fmt::Display) -> ServerError {
    ServerError::Tls(format!("{}: {what}: {e}", path.display()))
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| tls_error(path, "cannot read", e))
}

fn certificates(path: &Path) -> Result<Vec<CertificateDer<'static>>> {
    let pem = read(path)?;
    let certs = CertificateDer::pem_slice_iter(&pem)
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| tls_error(path, "not PEM certificates", e))?;
    if certs.is_empty() {
        return Err(tls_error(
            path,
            "no certificate",
            "expected '-----BEGIN CERTIFICATE-----'",
        ));
    }
    Ok(certs)
}

/// Builds both acceptors from the files; every problem (a missing file, no certificate, a key
/// that does not match the certificate, a CA that does not parse) is an error naming the file.
pub fn acceptors(files: &TlsFiles) -> Result<Acceptors> {
    // ring, as tonic's client uses (`tls-ring`): aws-lc-rs would add post-quantum key
    // exchange, and a CMake build of its C library, which rustls 0.23.48 marks ring's lack of.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let chain = certificates(&files.cert)?;
    let key_pem = read(&files.key)?;
    let key = PrivateKeyDer::from_pem_slice(&key_pem)
        .map_err(|e| tls_error(&files.key, "no private key", e))?;
    let verifier = match &files.client_ca {
        Some(ca) => {
            let mut roots = rustls::RootCertStore::empty();
            for cert in certificates(ca)? {
                roots
                    .add(cert)
                    .map_err(|e| tls_error(ca, "not a CA certificate", e))?;
            }
            Some(
                rustls::server::WebPkiClientVerifier::builder_with_provider(
                    Arc::new(roots),
                    provider.clone(),
                )
                .allow_unauthenticated()
                .build()
                .map_err(|e| tls_error(ca, "unusable client CA", e))?,
            )
        }
        None => None,
    };
    let config = |alpn: &[u8]| -> Result<TlsAcceptor> {
        let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()
            .map_err(|e| ServerError::Tls(e.to_string()))?;
        let builder = match &verifier {
            Some(v) => builder.with_client_cert_verifier(v.clone()),
            None => builder.with_no_client_auth(),
        };
        let mut config = builder
            .with_single_cert(chain.clone(), key.clone_key())
            .map_err(|e| {
                tls_error(
                    &files.key,
                    &format!("does not go with {}", files.cert.display()),
                    e,
                )
            })?;
        config.alpn_protocols = vec![alpn.to_vec()];
        Ok(TlsAcceptor::from(Arc::new(config)))
    };
    Ok(Acceptors {
        grpc: config(b"h2")?,
        http: config(b"http/1.1")?,
    })
}

/// The identity in a verified client certificate (DER), or why it has none.
pub fn peer_identity(der: &[u8]) -> std::result::Result<PeerIdentity, String> {
    use x509_cert::der::asn1::{PrintableStringRef, Utf8StringRef};
    use x509_cert::der::Decode;
    let cert = x509_cert::Certificate::from_der(der).map_err(|e| e.to_string())?;
    let attribute = |oid| -> Option<String> {
        cert.tbs_certificate
            .subject
            .0
            .iter()
            .flat_map(|rdn| rdn.0.iter())
            .find(|atv| atv.oid == oid)
            .and_then(|atv| {
                atv.value
                    .decode_as::<Utf8StringRef<'_>>()
                    .map(|s| s.as_str().to_owned())
                    .or_else(|_| {
                        atv.value
                            .decode_as::<PrintableStringRef<'_>>()
                            .map(|s| s.as_str().to_owned())
                    })
                    .ok()
            })
    };
    Ok(PeerIdentity {
        common_name: attribute(x509_cert::der::oid::db::rfc4519::CN),
        organizational_unit: attribute(x509_cert::der::oid::db::rfc4519::OU),
    })
}

/// The identity of a finished handshake's client certificate, if it presented one.
pub fn connection_identity(conn: &rustls::ServerConnection) -> PeerCertificate {
    let Some(leaf) = conn.peer_certificates().and_then(|c| c.first()) else {
        return PeerCertificate(None);
    };
    match peer_identity(leaf.as_ref()) {
        Ok(id) => PeerCertificate(Some(Arc::new(id))),
        Err(e) => {
            // It chained to the CA, so rustls parsed it; x509-cert should too.
            tracing::warn!(error = %e, "client certificate subject does not decode");
            PeerCertificate(Some(Arc::new(PeerIdentity {
                common_name: None,
                organizational_unit: None,
            })))
        }
    }
}
