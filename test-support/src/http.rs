//! One HTTP client for every test, on `ureq`: plain GETs, and GETs over TLS trusting a given CA
//! and presenting a client certificate. Every status is returned, not turned into an error;
//! errors are the connection's (refused, a TLS handshake that failed, a timeout).

use std::sync::Arc;
use std::time::Duration;

use ureq::tls::{Certificate, ClientCert, PrivateKey, RootCerts, TlsConfig, TlsProvider};

/// Bodies larger than this fail (a region picture is far smaller).
const MAX_BODY_BYTES: u64 = 64 << 20;

/// `(status, body)` of `GET url` with the extra `headers` (`("Authorization", "Bearer x")`).
pub fn get(url: &str, headers: &[(&str, &str)]) -> Result<(u16, Vec<u8>), String> {
    call(&agent(None), url, headers)
}

/// `(status, body)` of `GET url` (an `https://` URL) trusting the PEM CA certificate(s)
/// `ca_pem`, presenting `client` (PEM certificate chain, PEM key) when given.
pub fn get_tls(
    url: &str,
    ca_pem: &str,
    client: Option<(&str, &str)>,
    headers: &[(&str, &str)],
) -> Result<(u16, Vec<u8>), String> {
    let roots: Vec<Certificate<'static>> = ureq::tls::parse_pem(ca_pem.as_bytes())
        .filter_map(|item| match item {
            Ok(ureq::tls::PemItem::Certificate(c)) => Some(Ok(c)),
            Ok(_) => None,
            Err(e) => Some(Err(e.to_string())),
        })
        .collect::<Result<_, _>>()?;
    let client_cert = client
        .map(|(cert, key)| -> Result<ClientCert, String> {
            let chain: Vec<Certificate<'static>> = ureq::tls::parse_pem(cert.as_bytes())
                .filter_map(|item| match item {
                    Ok(ureq::tls::PemItem::Certificate(c)) => Some(Ok(c)),
                    Ok(_) => None,
                    Err(e) => Some(Err(e.to_string())),
                })
                .collect::<Result<_, _>>()?;
            let key = PrivateKey::from_pem(key.as_bytes()).map_err(|e| e.to_string())?;
            Ok(ClientCert::new_with_certs(&chain, key))
        })
        .transpose()?;
    // ring, as the server's TLS (rustls's own default would build aws-lc).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let tls = TlsConfig::builder()
        .provider(TlsProvider::Rustls)
        .root_certs(RootCerts::new_with_certs(&roots))
        .client_cert(client_cert)
        .unversioned_rustls_crypto_provider(provider)
        .build();
    call(&agent(Some(tls)), url, headers)
}

fn agent(tls: Option<TlsConfig>) -> ureq::Agent {
    let mut config = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(30)));
    if let Some(tls) = tls {
        config = config.tls_config(tls);
    }
    config.build().new_agent()
}

fn call(
    agent: &ureq::Agent,
    url: &str,
    headers: &[(&str, &str)],
) -> Result<(u16, Vec<u8>), String> {
    let mut request = agent.get(url);
    for (name, value) in headers {
        request = request.header(*name, *value);
    }
    let mut response = request.call().map_err(|e| e.to_string())?;
    let status = response.status().as_u16();
    let body = response
        .body_mut()
        .with_config()
        .limit(MAX_BODY_BYTES)
        .read_to_vec()
        .map_err(|e| e.to_string())?;
    Ok((status, body))
}
