//! TLS and client certificates end to end: certificates made in the test with rcgen (nothing
//! private is committed), a real server with `--tls-cert`/`--tls-key` (and `--client-ca` for
//! `--auth mtls`), the real `hrmap` CLI with `--ca-cert` and `--client-cert`/`--client-key`,
//! HTTPS to the HTTP listener. Shown: TLS gRPC and HTTP work with the right CA and fail
//! without it or with another one, plaintext to a TLS port fails, mTLS takes the role and the
//! vehicle id from the certificate, a certificate from another CA gets no access, and bad
//! certificate files stop the start with their names.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;

use hrmap_core::Pose2;
use hrmap_e2e::auth::{assert_ok, assert_refused, hrmap_as, new_token};
use hrmap_e2e::{bin_path, random_raster, write_inputs, ServerProcess, TestDb};

mod pki;
use pki::{path_str, write_ca, write_pair, Ca, Pki};

/// An HTTPS GET on `addr` trusting `ca_pem`, presenting `client` (cert, key PEM) when given,
/// with an optional bearer token: `(status, body)`, or the connection's error.
fn https_get(
    addr: SocketAddr,
    ca_pem: &str,
    client: Option<(&str, &str)>,
    token: Option<&str>,
    path: &str,
) -> Result<(u16, Vec<u8>), String> {
    let auth = token.map(|t| format!("Bearer {t}"));
    let headers: Vec<(&str, &str)> = auth.iter().map(|a| ("Authorization", a.as_str())).collect();
    hrmap_e2e::http::get_tls(&format!("https://{addr}{path}"), ca_pem, client, &headers)
}

/// Four uploads' inputs in `dir`: (poses.csv, rasters.npy).
fn inputs(dir: &Path) -> (String, String) {
    let poses: Vec<Pose2> = (0..4)
        .map(|n| Pose2::new(n as f64 * 2.0, 1.0, 0.1).unwrap())
        .collect();
    let rasters: Vec<_> = (0..4).map(|n| random_raster(n, 100)).collect();
    let (p, r): (PathBuf, PathBuf) = write_inputs(dir, &poses, &rasters);
    (path_str(&p), path_str(&r))
}

#[test]
fn tls_serves_with_the_right_ca_and_refuses_plaintext_and_other_cas() {
    let pki = Pki::new();
    let other = Ca::new("Another CA");
    let other_pem = write_ca(pki.path(), "other", &other);
    let db = TestDb::sqlite("tls");
    let admin = new_token(db.url(), &["--role", "admin"]);
    let car1 = new_token(db.url(), &["--role", "vehicle", "--vehicle-id", "car-1"]);
    let reader = new_token(db.url(), &["--role", "reader"]);
    let server = ServerProcess::start_url(
        db.url(),
        "127.0.0.1:0",
        &[
            "--auth",
            "tokens",
            "--tls-cert",
            &pki.server.0,
            "--tls-key",
            &pki.server.1,
        ],
    );
    let https = format!("https://{}", server.grpc);
    let ca = ["--ca-cert", pki.ca_pem.as_str()];

    // gRPC over TLS with the CA that signed the server's certificate.
    let mut create = vec![
        "map", "create", "--server", &https, "--name", "boston", "--policy", "paper",
    ];
    create.extend_from_slice(&ca);
    assert_ok(&hrmap_as(Some(&admin), &create), "create over TLS");
    let (poses, rasters) = inputs(pki.path());
    let mut upload = vec![
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &https,
        "--map",
        "boston",
        "--poses",
        &poses,
        "--rasters",
        &rasters,
        "--vehicle-id",
        "car-1",
    ];
    upload.extend_from_slice(&ca);
    assert_ok(&hrmap_as(Some(&car1), &upload), "upload over TLS");
    let mut get = vec!["map", "get", "--server", &https, "--name", "boston"];
    get.extend_from_slice(&ca);
    let out = hrmap_as(Some(&reader), &get);
    assert_ok(&out, "get over TLS");
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("uploads=4"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );

    // No CA, another CA, plaintext to the TLS port, TLS options on a plaintext URL: refused
    // before any call, each with its reason.
    let list = |server_url: &str, extra: &[&str]| {
        let mut args = vec!["map", "list", "--server", server_url];
        args.extend_from_slice(extra);
        hrmap_as(Some(&reader), &args)
    };
    let stderr = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).into_owned();
    let out = list(&https, &[]);
    assert!(
        !out.status.success() && stderr(&out).contains("--ca-cert"),
        "{}",
        stderr(&out)
    );
    let out = list(&https, &["--ca-cert", &other_pem]);
    assert!(
        !out.status.success() && stderr(&out).contains("cannot connect"),
        "another CA: {}",
        stderr(&out)
    );
    assert!(
        stderr(&out).to_lowercase().contains("certificate"),
        "the reason names the certificate: {}",
        stderr(&out)
    );
    let plain = format!("http://{}", server.grpc);
    let out = list(&plain, &[]);
    assert!(
        !out.status.success(),
        "plaintext gRPC to a TLS port answered"
    );
    let out = list(&plain, &ca);
    assert!(
        !out.status.success() && stderr(&out).contains("use https://"),
        "{}",
        stderr(&out)
    );

    // HTTPS on the HTTP listener: health open, metrics with a reader token; plaintext HTTP to
    // it gets no response.
    let ca_text = pki.ca_text();
    let (status, body) = https_get(server.http, &ca_text, None, None, "/healthz").unwrap();
    assert_eq!((status, body.as_slice()), (200, b"ok\n".as_slice()));
    let (status, _) = https_get(server.http, &ca_text, None, None, "/metrics").unwrap();
    assert_eq!(status, 401);
    let other_text = std::fs::read_to_string(&other_pem).unwrap();
    let e = https_get(server.http, &other_text, None, None, "/healthz").unwrap_err();
    assert!(e.contains("certificate"), "{e}");
    let (status, body) = server.http_get("/healthz");
    assert_eq!(status, 400, "plaintext HTTP to the TLS port");
    assert!(String::from_utf8_lossy(&body).contains("speaks TLS"));
    let (status, body) = https_get(server.http, &ca_text, None, Some(&reader), "/metrics").unwrap();
    assert_eq!(status, 200);
    let text = String::from_utf8_lossy(&body);
    let failed: u64 = text
        .lines()
        .filter(|l| {
            l.starts_with("hrmap_connections_closed_total")
                && l.contains("reason=\"tls_handshake_failed\"")
        })
        .map(|l| l.rsplit(' ').next().unwrap().parse::<u64>().unwrap())
        .sum();
    assert!(
        failed >= 3,
        "TLS handshake failures counted: {failed}\n{text}"
    );
}

#[test]
fn mtls_takes_role_and_vehicle_from_the_certificate_and_refuses_other_cas() {
    let pki = Pki::new();
    let d = pki.path();
    let admin = write_pair(d, "admin", pki.ca.issue("ops", Some("admin"), false));
    let car1 = write_pair(d, "car1", pki.ca.issue("car-1", None, false));
    let reader = write_pair(
        d,
        "reader",
        pki.ca.issue("dashboard", Some("reader"), false),
    );
    let bad_ou = write_pair(d, "badou", pki.ca.issue("x", Some("root"), false));
    let rogue_ca = Ca::new("HRMap test CA");
    let rogue = write_pair(d, "rogue", rogue_ca.issue("car-1", None, false));
    let db = TestDb::sqlite("mtls");
    let server = pki.mtls_server(db.url());
    let https = format!("https://{}", server.grpc);
    let as_cert = |who: Option<&(String, String)>, args: &[&str]| {
        let mut all: Vec<&str> = args.to_vec();
        all.extend_from_slice(&["--server", &https, "--ca-cert", &pki.ca_pem]);
        if let Some((c, k)) = who {
            all.extend_from_slice(&["--client-cert", c, "--client-key", k]);
        }
        hrmap_as(None, &all)
    };
    let create = ["map", "create", "--name", "boston", "--policy", "paper"];
    assert_refused(&as_cert(None, &create), "UNAUTHENTICATED", "no certificate");
    assert_refused(
        &as_cert(Some(&car1), &create),
        "PERMISSION_DENIED",
        "a vehicle creates a map",
    );
    assert_refused(
        &as_cert(Some(&bad_ou), &create),
        "UNAUTHENTICATED",
        "an OU that is no role",
    );
    assert_ok(&as_cert(Some(&admin), &create), "admin creates");

    let (poses, rasters) = inputs(d);
    let upload = |who: &(String, String), vehicle: &str| {
        as_cert(
            Some(who),
            &[
                "upload",
                "--upload-strategy",
                "every-frame",
                "--map",
                "boston",
                "--poses",
                &poses,
                "--rasters",
                &rasters,
                "--vehicle-id",
                vehicle,
            ],
        )
    };
    assert_refused(&upload(&car1, "car-2"), "PERMISSION_DENIED", "another id");
    assert_refused(&upload(&reader, "dashboard"), "PERMISSION_DENIED", "reader");
    let out = upload(&rogue, "car-1");
    assert!(
        !out.status.success(),
        "a certificate from another CA (same names) uploaded"
    );
    assert_ok(&upload(&car1, "car-1"), "car-1 as itself");

    let get = ["map", "get", "--name", "boston"];
    let out = as_cert(Some(&reader), &get);
    assert_ok(&out, "reader reads");
    let info = String::from_utf8_lossy(&out.stdout);
    assert!(info.contains("uploads=4"), "only car-1's uploads: {info}");
    assert_refused(
        &as_cert(None, &get),
        "UNAUTHENTICATED",
        "read without a cert",
    );
    // Bearer tokens are not read under mTLS.
    let token = new_token(db.url(), &["--role", "admin"]);
    let mut args = get.to_vec();
    args.extend_from_slice(&["--server", &https, "--ca-cert", &pki.ca_pem]);
    assert_refused(&hrmap_as(Some(&token), &args), "UNAUTHENTICATED", "token");

    // The HTTP listener: health without a certificate, metrics with a reader's, not a
    // vehicle's; another CA's certificate fails the handshake.
    let ca_text = pki.ca_text();
    let pem = |p: &(String, String)| {
        (
            std::fs::read_to_string(&p.0).unwrap(),
            std::fs::read_to_string(&p.1).unwrap(),
        )
    };
    let (r, v, x) = (pem(&reader), pem(&car1), pem(&rogue));
    let get = |client: Option<&(String, String)>, path: &str| {
        https_get(
            server.http,
            &ca_text,
            client.map(|(c, k)| (c.as_str(), k.as_str())),
            None,
            path,
        )
    };
    assert_eq!(get(None, "/healthz").unwrap().0, 200);
    assert_eq!(get(None, "/metrics").unwrap().0, 401);
    assert_eq!(get(Some(&v), "/metrics").unwrap().0, 403);
    assert_eq!(get(Some(&r), "/metrics").unwrap().0, 200);
    assert_eq!(get(Some(&v), "/maps/boston/tiles/0/0.png").unwrap().0, 200);
    // TLS 1.3 reports a refused client certificate after the handshake: no response.
    assert!(
        get(Some(&x), "/healthz").is_err(),
        "another CA's certificate got an answer"
    );
}

#[test]
fn bad_tls_settings_stop_the_start_with_the_reason() {
    let pki = Pki::new();
    let other = write_pair(
        pki.path(),
        "other",
        Ca::new("x").issue("hrmap-server", None, true),
    );
    let missing = path_str(&pki.path().join("missing.crt"));
    let not_pem = path_str(&pki.path().join("not.pem"));
    std::fs::write(&not_pem, "hello").unwrap();
    let db = TestDb::sqlite("tls-bad");
    let (cert, key) = (pki.server.0.as_str(), pki.server.1.as_str());
    for (args, why) in [
        (
            vec!["--tls-cert", &missing, "--tls-key", key],
            "missing.crt",
        ),
        (
            vec!["--tls-cert", &not_pem, "--tls-key", key],
            "no certificate",
        ),
        (
            vec!["--tls-cert", cert, "--tls-key", &not_pem],
            "no private key",
        ),
        (
            vec!["--tls-cert", cert, "--tls-key", &other.1],
            "does not go with",
        ),
        (vec!["--auth", "mtls"], "--client-ca"),
        (
            vec!["--auth", "mtls", "--tls-cert", cert, "--tls-key", key],
            "--client-ca",
        ),
        (
            vec![
                "--tls-cert",
                cert,
                "--tls-key",
                key,
                "--client-ca",
                &pki.ca_pem,
            ],
            "--auth mtls",
        ),
        (vec!["--tls-cert", cert], "--tls-key"),
    ] {
        let out = Command::new(bin_path("hrmap-server"))
            .args(["serve", "--db", db.url(), "--grpc", "127.0.0.1:0"])
            .args(["--http", "127.0.0.1:0"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(why),
            "{args:?}: expected a refusal naming {why:?}, got {:?}: {err}",
            out.status
        );
    }
}

/// Two cluster nodes on one PostgreSQL database, each with TLS and `--auth tokens`: a token
/// made once works on both, an upload through one is read through the other over TLS, and a
/// revocation takes effect on both within the 2 s token cache.
#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn tls_and_tokens_hold_on_every_node_of_a_cluster() {
    let pki = Pki::new();
    let db = TestDb::postgres("tls_cluster");
    let node = |id: &str| {
        ServerProcess::start_node(
            db.url(),
            id,
            &[
                "--auth",
                "tokens",
                "--tls-cert",
                &pki.server.0,
                "--tls-key",
                &pki.server.1,
            ],
        )
    };
    let (a, b) = (node("a"), node("b"));
    let admin = new_token(db.url(), &["--role", "admin"]);
    let car = new_token(db.url(), &["--role", "vehicle", "--vehicle-id", "car-1"]);
    let reader_out = new_token(db.url(), &["--role", "reader"]);
    let (url_a, url_b) = (format!("https://{}", a.grpc), format!("https://{}", b.grpc));
    let run = |token: &str, url: &str, args: &[&str]| {
        let mut all = args.to_vec();
        all.extend_from_slice(&["--server", url, "--ca-cert", &pki.ca_pem]);
        hrmap_as(Some(token), &all)
    };
    assert_ok(
        &run(
            &admin,
            &url_a,
            &["map", "create", "--name", "m", "--policy", "paper"],
        ),
        "create on a",
    );
    let (poses, rasters) = inputs(pki.path());
    let upload = [
        "upload",
        "--upload-strategy",
        "every-frame",
        "--map",
        "m",
        "--poses",
        &poses,
        "--rasters",
        &rasters,
    ];
    let mut as_car = upload.to_vec();
    as_car.extend_from_slice(&["--vehicle-id", "car-1"]);
    assert_ok(&run(&car, &url_a, &as_car), "upload on a");
    let out = run(&reader_out, &url_b, &["map", "get", "--name", "m"]);
    assert_ok(&out, "read on b");
    assert!(String::from_utf8_lossy(&out.stdout).contains("uploads=4"));

    let id = reader_out.split('_').nth(1).expect("token id").to_owned();
    hrmap_e2e::auth::token_cmd(db.url(), &["revoke", "--id", &id]);
    std::thread::sleep(std::time::Duration::from_millis(2500));
    for url in [&url_a, &url_b] {
        assert_refused(
            &run(&reader_out, url, &["map", "get", "--name", "m"]),
            "UNAUTHENTICATED",
            "revoked token",
        );
    }
    a.terminate();
    b.terminate();
}
