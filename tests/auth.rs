//! Access control end to end (`--auth tokens`): tokens made with `hrmap-server token create`,
//! a real server, the real `hrmap` CLI. Every role's allowed and denied calls, a wrong vehicle
//! id, an expired and a revoked token, upload ids scoped by vehicle, `/metrics` behind a
//! token while `/healthz` stays open, and protected mode refusing a public address without
//! `--auth`.

use std::process::{Command, Output};
use std::time::Duration;

use hrmap_core::Pose2;
use hrmap_e2e::auth::{assert_ok, assert_refused, hrmap_as, new_token, token_cmd};
use hrmap_e2e::{bin_path, random_raster, write_inputs, ServerProcess, TestDb};

#[test]
fn tokens_allow_each_role_its_calls_and_nothing_else() {
    let db = TestDb::sqlite("auth");
    let url = db.url().to_owned();
    let admin = new_token(&url, &["--role", "admin"]);
    let car1 = new_token(
        &url,
        &[
            "--role",
            "vehicle",
            "--vehicle-id",
            "car-1",
            "--maps",
            "boston",
        ],
    );
    let car2 = new_token(&url, &["--role", "vehicle", "--vehicle-id", "car-2"]);
    let reader = new_token(&url, &["--role", "reader", "--maps", "boston"]);
    let short = new_token(&url, &["--role", "reader", "--expires-in-s", "1"]);
    let server = ServerProcess::start_url(&url, "127.0.0.1:0", &["--auth", "tokens"]);
    let s = server.url();

    let dir = tempfile::tempdir().unwrap();
    let poses: Vec<Pose2> = (0..4)
        .map(|n| Pose2::new(n as f64 * 2.0, 1.0, 0.1).unwrap())
        .collect();
    let rasters: Vec<_> = (0..4).map(|n| random_raster(n, 100)).collect();
    let (poses_csv, rasters_npy) = write_inputs(dir.path(), &poses, &rasters);
    let (poses_csv, rasters_npy) = (poses_csv.to_str().unwrap(), rasters_npy.to_str().unwrap());
    let upload = |token: Option<&str>, map: &str, vehicle: &str| {
        hrmap_as(
            token,
            &[
                "upload",
                "--upload-strategy",
                "every-frame",
                "--server",
                &s,
                "--map",
                map,
                "--poses",
                poses_csv,
                "--rasters",
                rasters_npy,
                "--vehicle-id",
                vehicle,
                "--id-prefix",
                "x-",
            ],
        )
    };
    let create = |token: Option<&str>, name: &str| {
        hrmap_as(
            token,
            &[
                "map", "create", "--server", &s, "--name", name, "--policy", "paper",
            ],
        )
    };
    let set_anchor = |token: Option<&str>, map: &str| {
        hrmap_as(
            token,
            &[
                "map",
                "set-anchor",
                "--server",
                &s,
                "--name",
                map,
                "--anchor",
                "preset:av2/PIT",
                "--force",
            ],
        )
    };
    let region = |token: Option<&str>, map: &str| {
        let out = dir.path().join(format!("{map}-region.npy"));
        hrmap_as(
            token,
            &[
                "region",
                "--server",
                &s,
                "--map",
                map,
                "--origin",
                "-50,-50",
                "--size",
                "100,100",
                "--out",
                out.to_str().unwrap(),
            ],
        )
    };

    // No token, a malformed one, an unknown one.
    assert_refused(&create(None, "boston"), "UNAUTHENTICATED", "no token");
    assert_refused(
        &hrmap_as(None, &["map", "list", "--server", &s]),
        "UNAUTHENTICATED",
        "list",
    );
    assert_refused(
        &create(Some("nonsense"), "boston"),
        "UNAUTHENTICATED",
        "malformed",
    );
    let forged = format!("hrmap_1_{}", "0".repeat(64));
    assert_refused(
        &create(Some(&forged), "boston"),
        "UNAUTHENTICATED",
        "forged",
    );

    // admin: creates maps, reads; does not upload.
    assert_ok(&create(Some(&admin), "boston"), "admin creates");
    assert_ok(&create(Some(&admin), "paris"), "admin creates");
    assert_ok(&set_anchor(Some(&admin), "boston"), "admin anchors");
    assert_refused(
        &upload(Some(&admin), "boston", "car-1"),
        "PERMISSION_DENIED",
        "admin uploads",
    );

    // vehicle: uploads as itself to its maps, reads them; nothing else.
    assert_ok(
        &upload(Some(&car1), "boston", "car-1"),
        "car-1 uploads to boston",
    );
    assert_refused(
        &upload(Some(&car1), "boston", "car-2"),
        "PERMISSION_DENIED",
        "claims car-2",
    );
    assert_refused(
        &upload(Some(&car1), "paris", "car-1"),
        "PERMISSION_DENIED",
        "outside its maps",
    );
    assert_refused(
        &create(Some(&car1), "rome"),
        "PERMISSION_DENIED",
        "vehicle creates",
    );
    assert_refused(
        &set_anchor(Some(&car1), "boston"),
        "PERMISSION_DENIED",
        "vehicle anchors",
    );
    assert_ok(&region(Some(&car1), "boston"), "car-1 reads boston");
    assert_refused(
        &region(Some(&car1), "paris"),
        "PERMISSION_DENIED",
        "car-1 reads paris",
    );
    let list = hrmap_as(Some(&car1), &["map", "list", "--server", &s]);
    assert_ok(&list, "car-1 lists");
    let listed = String::from_utf8_lossy(&list.stdout);
    assert!(
        listed.contains("boston") && !listed.contains("paris"),
        "{listed}"
    );

    // Upload ids are scoped by vehicle: car-2's "x-0".. are its own, not car-1's duplicates,
    // even with other content at the same ids.
    let before = hrmap_as(
        Some(&admin),
        &["map", "get", "--server", &s, "--name", "boston"],
    );
    assert_ok(&before, "info");
    assert_ok(
        &upload(Some(&car2), "boston", "car-2"),
        "car-2 uploads the same ids",
    );
    let after = hrmap_as(
        Some(&admin),
        &["map", "get", "--server", &s, "--name", "boston"],
    );
    let uploads = |o: &Output| -> String {
        String::from_utf8_lossy(&o.stdout)
            .split_whitespace()
            .skip_while(|w| !w.starts_with("uploads"))
            .take(2)
            .collect::<Vec<_>>()
            .join(" ")
    };
    assert_ne!(
        uploads(&before),
        uploads(&after),
        "car-2's uploads were taken as car-1's"
    );

    // reader: reads its maps, writes nothing.
    assert_ok(&region(Some(&reader), "boston"), "reader reads");
    assert_refused(
        &region(Some(&reader), "paris"),
        "PERMISSION_DENIED",
        "reader outside scope",
    );
    assert_refused(
        &upload(Some(&reader), "boston", "car-1"),
        "PERMISSION_DENIED",
        "reader uploads",
    );
    assert_refused(
        &create(Some(&reader), "rome"),
        "PERMISSION_DENIED",
        "reader creates",
    );
    assert_refused(
        &set_anchor(Some(&reader), "boston"),
        "PERMISSION_DENIED",
        "reader anchors",
    );

    // HTTP: health open; metrics and pictures need a token.
    let (status, _) = server.http_get("/healthz");
    assert_eq!(status, 200);
    let (status, _) = server.http_get("/readyz");
    assert_eq!(status, 200);
    let (status, _) = server.http_get("/metrics");
    assert_eq!(status, 401);
    let (status, _) = server.http_get("/maps/boston/tiles/0/0.png");
    assert_eq!(status, 401);
    let (status, body) = http_get_with(&server, "/metrics", &reader);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let (status, _) = http_get_with(&server, "/metrics", &car1);
    assert_eq!(status, 403, "a vehicle token reads no metrics");
    let (status, _) = http_get_with(&server, "/maps/boston/tiles/0/0.png", &car1);
    assert_eq!(status, 200, "car-1 sees its map");
    let (status, _) = http_get_with(&server, "/maps/paris/tiles/0/0.png", &car1);
    assert_eq!(status, 403, "car-1 does not see paris");

    // Expiry and revocation.
    std::thread::sleep(Duration::from_millis(2500));
    assert_refused(
        &region(Some(&short), "boston"),
        "UNAUTHENTICATED",
        "expired",
    );
    let reader_id = reader.split('_').nth(1).unwrap().to_owned();
    token_cmd(&url, &["revoke", "--id", &reader_id]);
    std::thread::sleep(Duration::from_millis(2500));
    let out = region(Some(&reader), "boston");
    assert_refused(&out, "UNAUTHENTICATED", "revoked");
    assert!(String::from_utf8_lossy(&out.stderr).contains("revoked"));
    let list = token_cmd(&url, &["list"]);
    assert!(
        list.contains("revoked") && list.contains("expired"),
        "{list}"
    );
    assert!(
        !list.contains(reader.split('_').nth(2).unwrap()),
        "a secret is listed"
    );
    server.terminate();
}

/// GET `path` with `authorization: Bearer token`.
fn http_get_with(server: &ServerProcess, path: &str, token: &str) -> (u16, Vec<u8>) {
    hrmap_e2e::http_get_with(
        server.http,
        path,
        &[&format!("Authorization: Bearer {token}")],
    )
}

#[test]
fn a_public_address_without_auth_is_refused_and_bad_tokens_are_not_made() {
    let db = TestDb::sqlite("protected");
    let out = Command::new(bin_path("hrmap-server"))
        .args([
            "serve",
            "--db",
            db.url(),
            "--grpc",
            "0.0.0.0:0",
            "--http",
            "127.0.0.1:0",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("protected mode") && err.contains("--auth tokens"),
        "{err}"
    );
    // --auth off on a public address starts, with a warning.
    let server = ServerProcess::start_url(db.url(), "0.0.0.0:0", &["--auth", "off"]);
    server.terminate();
    for (args, why) in [
        (&["create", "--role", "vehicle"][..], "needs --vehicle-id"),
        (
            &["create", "--role", "reader", "--vehicle-id", "a"][..],
            "for vehicle tokens",
        ),
        (
            &["create", "--role", "vehicle", "--vehicle-id", "a/b"][..],
            "vehicle id 'a/b'",
        ),
        (&["revoke", "--id", "99"][..], "no token 99"),
    ] {
        let out = Command::new(bin_path("hrmap-server"))
            .arg("token")
            .args(args)
            .args(["--db", db.url()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(why),
            "{args:?}: {err}"
        );
    }
    let list = token_cmd(db.url(), &["list"]);
    assert_eq!(list.lines().count(), 1, "nothing was created: {list}");
}

/// `--vehicle-rate`/`--vehicle-burst`: a vehicle past its burst is refused RESOURCE_EXHAUSTED
/// with a retry hint while another vehicle goes on; `--max-speed-mps`: a pose further than a
/// car can drive since the vehicle's previous upload is FAILED_PRECONDITION, counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn limits_refuse_a_vehicle_over_its_rate_and_an_implausible_jump() {
    use hrmap_client::ClientError;
    let db = TestDb::sqlite("limits");
    let server = ServerProcess::start_url(
        db.url(),
        "127.0.0.1:0",
        &[
            "--vehicle-rate",
            "2",
            "--vehicle-burst",
            "3",
            "--max-speed-mps",
            "70",
        ],
    );
    let mut conn =
        hrmap_e2e::connect_with_map(&server.url(), "m", &hrmap_core::Policy::paper()).await;
    let raster = random_raster(1, 50);
    for n in 0..3 {
        send(&mut conn, &raster, "a", n, n as f64 * 0.1, n as f64)
            .await
            .unwrap();
    }
    match send(&mut conn, &raster, "a", 3, 0.3, 3.0).await {
        Err(ClientError::Status {
            code, retry_after, ..
        }) => {
            assert_eq!(code, tonic::Code::ResourceExhausted);
            let wait = retry_after.expect("a retry hint");
            assert!(
                wait > Duration::ZERO && wait <= Duration::from_millis(500),
                "{wait:?}"
            );
        }
        other => panic!("expected RESOURCE_EXHAUSTED, got {other:?}"),
    }
    send(&mut conn, &raster, "b", 0, 0.0, 0.0).await.unwrap();
    tokio::time::sleep(Duration::from_millis(600)).await;
    // 1 s after its last upload, 500 m away: no car does that.
    let e = send(&mut conn, &raster, "a", 4, 1.2, 502.0)
        .await
        .unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("FAILED_PRECONDITION") && text.contains("moved"),
        "{text}"
    );
    send(&mut conn, &raster, "a", 5, 1.2, 40.0).await.unwrap();
    let (status, body) = server.http_get("/metrics");
    assert_eq!(status, 200);
    let body = String::from_utf8(body).unwrap();
    assert!(body.contains("hrmap_uploads_implausible_total 1"), "{body}");
    server.terminate();
}

/// One upload of `vehicle` (id `vehicle-n`) at `x_m`, timestamp `t_s`.
async fn send(
    conn: &mut hrmap_client::MapConnection,
    raster: &hrmap_core::LocalRaster,
    vehicle: &str,
    n: usize,
    t_s: f64,
    x_m: f64,
) -> hrmap_client::Result<()> {
    let id = format!("{vehicle}-{n}");
    let up = hrmap_client::upload::Upload {
        map: "m",
        vehicle_id: vehicle,
        upload_id: &id,
        timestamp_ns: (t_s * 1e9) as i64,
        pose: Pose2::new(x_m, 0.0, 0.0).unwrap(),
        raster,
    };
    conn.upload(&up, true).await.map(|_| ())
}
