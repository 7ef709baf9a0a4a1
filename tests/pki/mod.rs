//! Certificates made in a test with rcgen (nothing private is committed): a CA, the
//! certificates it signs for a server on 127.0.0.1 or a client, written as PEM files. Shared by
//! the TLS tests (`mod pki;` in `tests/tls.rs` and `tests/c_api.rs`).

#![allow(dead_code)] // each test uses its part

use std::net::{IpAddr, Ipv4Addr};
use std::path::Path;

use rcgen::{
    BasicConstraints, Certificate, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose, SanType,
};

/// A certificate authority made for the test.
pub struct Ca {
    pub cert: Certificate,
    pub key: KeyPair,
}

impl Ca {
    pub fn new(name: &str) -> Self {
        let key = KeyPair::generate().unwrap();
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let cert = params.self_signed(&key).unwrap();
        Self { cert, key }
    }

    /// A leaf certificate and key (PEM) for `cn` (and `ou`), for 127.0.0.1 as a server or as a
    /// client.
    pub fn issue(&self, cn: &str, ou: Option<&str>, server: bool) -> (String, String) {
        let key = KeyPair::generate().unwrap();
        let mut params = CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
        params
            .subject_alt_names
            .push(SanType::IpAddress(IpAddr::V4(Ipv4Addr::LOCALHOST)));
        params.distinguished_name.push(DnType::CommonName, cn);
        if let Some(ou) = ou {
            params
                .distinguished_name
                .push(DnType::OrganizationalUnitName, ou);
        }
        params.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        let cert = params.signed_by(&key, &self.cert, &self.key).unwrap();
        (cert.pem(), key.serialize_pem())
    }
}

/// Writes `name.crt` and `name.key` into `dir`.
pub fn write_pair(dir: &Path, name: &str, (cert, key): (String, String)) -> (String, String) {
    let (c, k) = (
        dir.join(format!("{name}.crt")),
        dir.join(format!("{name}.key")),
    );
    std::fs::write(&c, cert).unwrap();
    std::fs::write(&k, key).unwrap();
    (path_str(&c), path_str(&k))
}

pub fn path_str(p: &Path) -> String {
    p.to_str().unwrap().to_owned()
}

pub fn write_ca(dir: &Path, name: &str, ca: &Ca) -> String {
    let p = dir.join(format!("{name}.pem"));
    std::fs::write(&p, ca.cert.pem()).unwrap();
    path_str(&p)
}

/// Certificates of one test: a CA, a server certificate it signed, in `dir`.
pub struct Pki {
    dir: tempfile::TempDir,
    /// The CA.
    pub ca: Ca,
    /// Its certificate's PEM file.
    pub ca_pem: String,
    /// The server's certificate and key files (for 127.0.0.1 and localhost).
    pub server: (String, String),
}

impl Pki {
    pub fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let ca = Ca::new("HRMap test CA");
        let ca_pem = write_ca(dir.path(), "ca", &ca);
        let server = write_pair(dir.path(), "server", ca.issue("hrmap-server", None, true));
        Self {
            dir,
            ca,
            ca_pem,
            server,
        }
    }

    /// A server started on `db` with TLS and `--auth mtls` trusting this CA's clients.
    pub fn mtls_server(&self, db: &str) -> hrmap_e2e::ServerProcess {
        hrmap_e2e::ServerProcess::start_url(
            db,
            "127.0.0.1:0",
            &[
                "--auth",
                "mtls",
                "--tls-cert",
                &self.server.0,
                "--tls-key",
                &self.server.1,
                "--client-ca",
                &self.ca_pem,
            ],
        )
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    pub fn ca_text(&self) -> String {
        std::fs::read_to_string(&self.ca_pem).unwrap()
    }
}
