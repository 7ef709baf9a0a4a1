//! The map viewer in a real browser (headless Chromium from Debian's packages, driven by
//! playwright-core; `scripts/browser-env` installs both): a real server, real uploads through
//! the CLI, the page's pictures read back pixel by pixel, a new upload appearing without a
//! reload, and the same with auth on through the sign-in page. Plus the viewer's HTTP routes
//! as a client without a browser sees them.

use hrmap_core::{LocalRaster, Pose2, LOCAL_COLS, LOCAL_ROWS};
use hrmap_e2e::auth::{assert_ok, hrmap_as, new_token};
use hrmap_e2e::{hrmap_ok, http_get_with, write_inputs, Browser, ServerProcess};

/// A raster with every pixel of channel `k` set.
fn filled(k: usize) -> LocalRaster {
    let mut raster = LocalRaster::zeros();
    for r in 0..LOCAL_ROWS {
        for c in 0..LOCAL_COLS {
            raster.set(k, r, c, 1);
        }
    }
    raster
}

/// Poses whose windows (60 x 30 m) lie inside tile (0, 0) (76.8 m a side).
fn poses(n: usize) -> Vec<Pose2> {
    (0..n)
        .map(|i| Pose2::new(36.0 + i as f64, 38.0, 0.0).unwrap())
        .collect()
}

fn upload(
    token: Option<&str>,
    url: &str,
    map: &str,
    dir: &std::path::Path,
    poses: &[Pose2],
    rasters: &[LocalRaster],
) {
    // A folder of its own for each upload's input files.
    let sub = tempfile::tempdir_in(dir).unwrap();
    let (p, r) = write_inputs(sub.path(), poses, rasters);
    let out = hrmap_as(
        token,
        &[
            "upload",
            "--upload-strategy",
            "every-frame",
            "--server",
            url,
            "--map",
            map,
            "--vehicle-id",
            "car-1",
            "--poses",
            p.to_str().unwrap(),
            "--rasters",
            r.to_str().unwrap(),
        ],
    );
    assert_ok(&out, "upload");
}

fn body(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn the_viewer_draws_the_map_and_a_new_upload_without_a_reload() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("v.db"), &[]);
    let url = server.url();
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "viewed", "--policy", "paper",
    ]);
    upload(
        None,
        &url,
        "viewed",
        dir.path(),
        &poses(3),
        &vec![filled(0); 3],
    );

    // Without a browser: the list, the page, a missing map, the data the page polls.
    let (status, index) = server.http_get("/");
    assert_eq!(status, 200);
    assert!(
        body(&index).contains("<a href=\"/view/viewed\">viewed</a>"),
        "{}",
        body(&index)
    );
    let (status, page) = server.http_get("/view/viewed");
    assert_eq!(status, 200);
    assert!(body(&page).contains("data-map=\"viewed\""));
    let (status, missing) = server.http_get("/view/nowhere");
    assert_eq!(status, 404, "{}", body(&missing));
    assert!(body(&missing).contains("no map named nowhere"));
    let (status, live) = server.http_get("/maps/viewed/live.json");
    assert_eq!(status, 200);
    let live: serde_json::Value = serde_json::from_slice(&live).unwrap();
    assert_eq!(live["tiles"], serde_json::json!([[0, 0, 3]]), "{live}");
    assert_eq!(live["head"], 3);
    assert_eq!(live["uploads"].as_array().unwrap().len(), 3);
    let (status, _) = server.http_get("/maps/viewed/levels/9/0/0.png");
    assert_eq!(status, 400);

    let mut browser = Browser::start();
    let opened = browser.ok(&format!("open http://{}/view/viewed", server.http));
    assert_eq!(opened["title"], "viewed · HRMap");
    // The divider channel (red) is drawn where the uploads were, and only there.
    let tile = browser.ok("tile 0/0/0 r");
    let lit = tile["lit"].as_array().unwrap();
    assert!(lit[0].as_u64().unwrap() > 10_000, "{tile}");
    assert_eq!(
        (lit[1].as_u64(), lit[2].as_u64()),
        (Some(0), Some(0)),
        "{tile}"
    );
    let empty = browser.ok("absent 0/1/1");
    assert!(empty["src"].is_null(), "{empty}");
    browser.ok("poses 3");
    // The map's vectors over the pictures: the divider block thinned to lines.
    let vectors = browser.ok("vectors 1");
    assert!(
        vectors["note"].as_str().unwrap().starts_with("vectors: "),
        "{vectors}"
    );

    // A new upload, boundary (green) at the same place: it appears without a reload.
    upload(None, &url, "viewed", dir.path(), &poses(1), &[filled(2)]);
    let tile = browser.ok("tile 0/0/0 g");
    assert!(tile["src"].as_str().unwrap().contains("v=4"), "{tile}");
    browser.ok("poses 4");
    let status = browser.ok("status");
    assert_eq!(status["notReloaded"], true, "{status}");
    assert_eq!(status["head"], 4, "{status}");
}

#[test]
fn with_auth_on_the_viewer_takes_a_reader_token() {
    let dir = tempfile::tempdir().unwrap();
    let db = format!("sqlite://{}", dir.path().join("a.db").display());
    let admin = new_token(&db, &["--role", "admin"]);
    let reader = new_token(&db, &["--role", "reader", "--maps", "seen"]);
    let vehicle = new_token(&db, &["--role", "vehicle", "--vehicle-id", "car-1"]);
    let server = ServerProcess::start_url(&db, "127.0.0.1:0", &["--auth", "tokens"]);
    let url = server.url();
    for name in ["seen", "hidden"] {
        assert_ok(
            &hrmap_as(
                Some(&admin),
                &[
                    "map", "create", "--server", &url, "--name", name, "--policy", "paper",
                ],
            ),
            "create",
        );
    }
    upload(
        Some(&vehicle),
        &url,
        "seen",
        dir.path(),
        &poses(2),
        &vec![filled(1); 2],
    );

    // No credentials: the sign-in page, and no data.
    let (status, page) = server.http_get("/");
    assert_eq!(status, 401);
    assert!(
        body(&page).contains("<form id=\"signin\">"),
        "{}",
        body(&page)
    );
    let (status, _) = server.http_get("/maps/seen/live.json");
    assert_eq!(status, 401);
    let (status, _) = server.http_get("/maps/seen/levels/0/0/0.png");
    assert_eq!(status, 401);
    // The reader's cookie: its maps only.
    let cookie = format!("Cookie: theme=dark; hrmap_token={reader}");
    let (status, index) = http_get_with(server.http, "/", &[&cookie]);
    assert_eq!(status, 200);
    assert!(body(&index).contains("/view/seen") && !body(&index).contains("hidden"));
    let (status, _) = http_get_with(server.http, "/view/hidden", &[&cookie]);
    assert_eq!(status, 403);
    let (status, _) = http_get_with(server.http, "/maps/seen/levels/3/0/0.png", &[&cookie]);
    assert_eq!(status, 200);
    let (status, _) = http_get_with(server.http, "/", &["Cookie: hrmap_token=hrmap_1_forged"]);
    assert_eq!(status, 401);

    // In the browser: the sign-in page, then the map.
    let mut browser = Browser::start();
    let first = browser.ok(&format!("open http://{}/view/seen", server.http));
    assert_eq!(
        (&first["signin"], &first["status"]),
        (&serde_json::json!(true), &serde_json::json!(401)),
        "{first}"
    );
    let signed = browser.ok(&format!("signin {reader}"));
    assert_eq!(signed["title"], "seen · HRMap");
    // ped_crossing is drawn in blue.
    let tile = browser.ok("tile 0/0/0 b");
    assert!(tile["lit"][2].as_u64().unwrap() > 10_000, "{tile}");
    browser.ok("poses 2");
}
