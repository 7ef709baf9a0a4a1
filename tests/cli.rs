//! The acceptance interface end to end: a real `hrmap-server` process on port 0, driven by the
//! real `hrmap` CLI; results compared with the core's reference map built in-process.

use hrmap_core::{Policy, Pose2, TileMap};
use hrmap_e2e::{hrmap, hrmap_ok, random_raster, read_npy, write_inputs, ServerProcess};

fn poses() -> Vec<Pose2> {
    // Around the origin (negative indices, four tiles), one far away, overlapping windows.
    [
        (0.05, -0.1, 0.6),
        (3.0, 1.5, 0.7),
        (-12.3, -40.2, -2.9),
        (250.0, -310.7, 1.2),
        (4.5, 2.0, 0.65),
    ]
    .iter()
    .map(|&(x, y, yaw)| Pose2::new(x, y, yaw).unwrap())
    .collect()
}

#[test]
fn cli_round_trip_matches_reference_for_both_policies() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    cli_round_trip(&server, &server, dir.path());
    server.terminate();
}

/// Two cluster nodes on one PostgreSQL database: the same round trip with every write through
/// one node and every read through the other.
#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn cli_round_trip_across_two_cluster_nodes() {
    let dir = tempfile::tempdir().unwrap();
    let db = hrmap_e2e::TestDb::postgres("cli_nodes");
    let node = |id: &str| ServerProcess::start_node(db.url(), id, &[]);
    let (writer, reader) = (node("w"), node("r"));
    cli_round_trip(&writer, &reader, dir.path());
    writer.terminate();
    reader.terminate();
}

/// Creates two maps (one per policy) and uploads through `writer`, then reads regions, local
/// maps, the map list and a tile picture through `reader`; all equal the core's reference.
fn cli_round_trip(writer: &ServerProcess, reader: &ServerProcess, dir: &std::path::Path) {
    let (url, read_url) = (writer.url(), reader.url());
    let (status, body) = reader.http_get("/healthz");
    assert_eq!((status, body.as_slice()), (200, b"ok\n".as_slice()));

    let poses = poses();
    let rasters: Vec<_> = (0..poses.len() as u64)
        .map(|s| random_raster(s, 150))
        .collect();
    let (poses_csv, rasters_npy) = write_inputs(dir, &poses, &rasters);

    for (name, policy) in [
        ("boston", Policy::paper()),
        ("official", Policy::hrmapnet()),
    ] {
        let kind = policy.kind.as_str();
        let out = hrmap_ok(&[
            "map", "create", "--server", &url, "--name", name, "--policy", kind,
        ]);
        assert!(out.contains(name), "{out}");
        hrmap_ok(&[
            "upload",
            "--upload-strategy",
            "every-frame",
            "--server",
            &url,
            "--map",
            name,
            "--poses",
            poses_csv.to_str().unwrap(),
            "--rasters",
            rasters_npy.to_str().unwrap(),
        ]);

        let mut reference = TileMap::new(policy);
        for (n, (pose, raster)) in poses.iter().zip(&rasters).enumerate() {
            reference.apply_upload(pose, &raster.pixel_masks(), n as u64 + 1);
        }

        // Region with a negative origin spanning four tiles.
        let region = dir.join(format!("{name}-region.npy"));
        hrmap_ok(&[
            "region",
            "--server",
            &read_url,
            "--map",
            name,
            "--origin",
            "-300,-250",
            "--size",
            "600,420",
            "--out",
            region.to_str().unwrap(),
        ]);
        let (shape, data) = read_npy(&region);
        assert_eq!(shape, vec![3, 420, 600]);
        assert_eq!(data, reference.region(-300, -250, 600, 420).unwrap());
        assert!(data.iter().any(|&v| v != policy.params.initial));

        // Local maps, thresholded and raw.
        for raw in [false, true] {
            let out = dir.join(format!("{name}-local-{raw}.npy"));
            let mut args = vec![
                "local-map",
                "--server",
                &read_url,
                "--map",
                name,
                "--poses",
                poses_csv.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ];
            if raw {
                args.push("--raw");
            }
            hrmap_ok(&args);
            let (shape, data) = read_npy(&out);
            assert_eq!(shape, vec![poses.len(), 3, 200, 100]);
            for (q, pose) in poses.iter().enumerate() {
                let values = reference.local_values(pose);
                let expected = if raw {
                    values.as_slice().to_vec()
                } else {
                    values.threshold(policy.params.s_th).as_slice().to_vec()
                };
                assert_eq!(
                    &data[q * 60_000..(q + 1) * 60_000],
                    expected.as_slice(),
                    "pose {q}"
                );
            }
        }
    }

    // The map list and a tile picture.
    let list = hrmap_ok(&["map", "list", "--server", &read_url]);
    assert!(
        list.contains("boston") && list.contains("official"),
        "{list}"
    );
    let (status, png) = reader.http_get("/maps/boston/tiles/-1/-1.png");
    assert_eq!(status, 200);
    assert_eq!(&png[1..4], b"PNG");
    let (status, _) = reader.http_get("/maps/nope/tiles/0/0.png");
    assert_eq!(status, 404);
    let (status, metrics) = writer.http_get("/metrics");
    assert_eq!(status, 200);
    let metrics = String::from_utf8(metrics).unwrap();
    assert!(
        metrics.contains("hrmap_uploads_total{result=\"accepted\"} 10"),
        "{metrics}"
    );
}

/// `hrmap map create` without `--policy` makes the recommended preset, `evidence`, and every
/// listing names a preset map by its preset; the paper rule stays available by name.
#[test]
fn a_new_map_gets_the_recommended_policy_and_is_listed_by_its_preset() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    let url = server.url();
    let created = hrmap_ok(&["map", "create", "--server", &url, "--name", "d"]);
    assert!(
        created.contains("policy evidence (initial=128 s_plus=17 s_minus=16 s_th=128"),
        "{created}"
    );
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "p", "--policy", "paper",
    ]);
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "c", "--s-plus", "20",
    ]);
    let get = hrmap_ok(&["map", "get", "--server", &url, "--name", "d"]);
    assert!(get.starts_with("d\tevidence (initial=128"), "{get}");
    let list = hrmap_ok(&["map", "list", "--server", &url]);
    let lines: Vec<&str> = list.lines().collect();
    assert_eq!(lines.len(), 3, "{list}");
    assert!(
        lines.iter().any(|l| l.starts_with("d\tevidence (")),
        "{list}"
    );
    assert!(
        lines.iter().any(|l| l.starts_with("p\tpaper (initial=0 ")),
        "{list}"
    );
    // Another parameter: the rule's name, not the preset's.
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("c\tpaper (initial=128 s_plus=20 ")),
        "{list}"
    );
    let (status, index) = server.http_get("/");
    assert_eq!(status, 200);
    let index = String::from_utf8(index).unwrap();
    assert!(index.contains("evidence (initial 128, S+ 17"), "{index}");
}

/// `hrmap upload` without a strategy sends what a vehicle's default strategy sends: the rows
/// fused by vote into compact updates, one every 200 m of the poses' path (here 60 rows 5 m
/// apart: two updates of up to 16 tiles each, or a few more), not one upload per row; a rerun
/// with the same prefix is all duplicates, and a prior stands where every row saw the element.
#[test]
fn upload_defaults_to_compact_votes_and_a_rerun_is_idempotent() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    let url = server.url();
    hrmap_ok(&["map", "create", "--server", &url, "--name", "v"]);
    let poses: Vec<Pose2> = (0..60)
        .map(|n| Pose2::new(n as f64 * 5.0, 0.0, 0.0).unwrap())
        .collect();
    // Every row sees a divider along the road's centre line (ego row 0..200, column 50).
    let mut values = vec![0u8; 3 * 200 * 100];
    for r in 0..200 {
        values[r * 100 + 50] = 1;
    }
    let line = hrmap_core::LocalRaster::from_values(values).unwrap();
    let rasters = vec![line; poses.len()];
    let (poses_csv, rasters_npy) = write_inputs(dir.path(), &poses, &rasters);
    let args = [
        "upload",
        "--server",
        &url,
        "--map",
        "v",
        "--poses",
        poses_csv.to_str().unwrap(),
        "--rasters",
        rasters_npy.to_str().unwrap(),
        "--id-prefix",
        "run-1",
    ];
    let first = hrmap_ok(&args);
    let uploads: usize = first
        .split(" in ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{first}"));
    assert!(first.starts_with("uploaded 60 rasters"), "{first}");
    assert!((2..=8).contains(&uploads), "{first}");
    assert!(
        first.contains(&format!("({uploads} applied, 0 duplicates)")),
        "{first}"
    );
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "v"]);
    assert!(info.contains(&format!("uploads={uploads}\t")), "{info}");
    let again = hrmap_ok(&args);
    assert!(
        again.contains(&format!("(0 applied, {uploads} duplicates)")),
        "{again}"
    );
    // The divider under the road's centre line is a prior (evidence: above 128) after one vote.
    let pose_csv = dir.path().join("one.csv");
    std::fs::write(&pose_csv, "x,y,yaw\n100.0,0.0,0.0\n").unwrap();
    let out = dir.path().join("prior.npy");
    hrmap_ok(&[
        "local-map",
        "--server",
        &url,
        "--map",
        "v",
        "--poses",
        pose_csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let (shape, prior) = read_npy(&out);
    assert_eq!(shape, [1, 3, 200, 100]);
    let centre: usize = (0..200).map(|r| usize::from(prior[r * 100 + 50])).sum();
    assert!(
        centre > 150,
        "{centre} of 200 centre-line pixels are a prior"
    );
    assert_eq!(
        prior[2 * 200 * 100..].iter().filter(|&&v| v == 1).count(),
        0
    );
}

#[test]
fn cli_rejects_bad_input_and_uploads_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("hrmap.db"), &[]);
    let url = server.url();
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "m", "--policy", "paper",
    ]);
    let dup = hrmap(&[
        "map", "create", "--server", &url, "--name", "m", "--policy", "paper",
    ]);
    assert!(!dup.status.success());
    assert!(String::from_utf8_lossy(&dup.stderr).contains("already exists"));

    let poses = poses();
    // A raster with a 2 in it: rejected before anything is sent.
    let mut rasters: Vec<_> = (0..poses.len() as u64)
        .map(|s| random_raster(s, 10))
        .collect();
    let mut values = rasters[3].as_slice().to_vec();
    values[5] = 2;
    let (poses_csv, _) = write_inputs(dir.path(), &poses, &rasters);
    let bad_npy = dir.path().join("bad.npy");
    std::fs::write(
        &bad_npy,
        hrmap_cli::formats::npy::encode(
            &[poses.len(), 3, 200, 100],
            hrmap_cli::formats::npy::Dtype::U8,
            &rasters
                .iter()
                .enumerate()
                .flat_map(|(n, r)| {
                    if n == 3 {
                        values.clone()
                    } else {
                        r.as_slice().to_vec()
                    }
                })
                .collect::<Vec<_>>(),
        ),
    )
    .unwrap();
    let out = hrmap(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "m",
        "--poses",
        poses_csv.to_str().unwrap(),
        "--rasters",
        bad_npy.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("raster 3"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Wrong count of rasters (4 rasters for 5 poses).
    rasters.pop();
    let short_dir = dir.path().join("short");
    std::fs::create_dir(&short_dir).unwrap();
    let (_, short_npy) = write_inputs(&short_dir, &poses[..poses.len() - 1], &rasters);
    let out = hrmap(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "m",
        "--poses",
        poses_csv.to_str().unwrap(),
        "--rasters",
        short_npy.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("4 rasters for 5 poses"));
    let rasters_npy = write_inputs(
        dir.path(),
        &poses,
        &(0..5).map(|s| random_raster(s, 10)).collect::<Vec<_>>(),
    )
    .1;

    // Unknown map.
    let out = hrmap(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "missing",
        "--poses",
        poses_csv.to_str().unwrap(),
        "--rasters",
        rasters_npy.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not found"));

    // A pose file with NaN.
    let nan_csv = dir.path().join("nan.csv");
    std::fs::write(&nan_csv, "x,y,yaw\n0,0,0\n1,NaN,0\n0,0,0\n0,0,0\n0,0,0\n").unwrap();
    let out = hrmap(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        &url,
        "--map",
        "m",
        "--poses",
        nan_csv.to_str().unwrap(),
        "--rasters",
        rasters_npy.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 3"));

    // Bad region arguments.
    let out = hrmap(&[
        "region",
        "--server",
        &url,
        "--map",
        "m",
        "--origin",
        "1;2",
        "--size",
        "3,3",
        "--out",
        dir.path().join("r.npy").to_str().unwrap(),
    ]);
    assert!(!out.status.success());

    // Nothing was uploaded by any of it.
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "m"]);
    assert!(info.contains("uploads=0"), "{info}");
    server.terminate();
}

#[test]
fn bad_database_url_and_unreachable_server_get_clear_errors() {
    let serve = |db: &str| {
        std::process::Command::new(hrmap_e2e::bin_path("hrmap-server"))
            .args([
                "serve",
                "--db",
                db,
                "--grpc",
                "127.0.0.1:0",
                "--http",
                "127.0.0.1:0",
            ])
            .output()
            .unwrap()
    };
    let out = serve("mysql://localhost/none");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unsupported database URL"));
    // PostgreSQL on a port nothing listens on: refused at once, with the cause.
    let out = serve("postgres://u@127.0.0.1:1/none");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cannot open database") && err.contains("Connection refused"),
        "{err}"
    );
    let out = serve("sqlite:///nonexistent-dir/for/sure/hrmap.db");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open database"));

    let out = hrmap(&["map", "list", "--server", "127.0.0.1:50051"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("http://HOST:PORT"));
    // A port nothing listens on (bound, then released).
    let port = hrmap_e2e::free_port();
    let out = hrmap(&[
        "map",
        "list",
        "--server",
        &format!("http://127.0.0.1:{port}"),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("Connection refused"));
}

/// One server per database: a second server is refused at start with the reason and the
/// holder's pid, while the first goes on serving; once the first dies (kill -9), the database
/// can be served again.
fn a_second_server_is_refused(db: &hrmap_e2e::TestDb) {
    let first = ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    let out = std::process::Command::new(hrmap_e2e::bin_path("hrmap-server"))
        .args(["serve", "--db", db.url()])
        .args(["--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("is in use by another hrmap-server")
            && err.contains(&format!("pid {}", first.pid()))
            && err.contains("PostgreSQL"),
        "{err}"
    );
    assert!(
        out.stdout.is_empty(),
        "the second server never became ready"
    );
    let (status, _) = first.http_get("/readyz");
    assert_eq!(status, 200);
    first.kill9();
    let again = ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    let (status, _) = again.http_get("/readyz");
    assert_eq!(status, 200);
    again.terminate();
}

/// SQLite: the file's lock (`PATH.lock`).
#[test]
fn a_second_server_on_the_same_sqlite_file_is_refused() {
    a_second_server_is_refused(&hrmap_e2e::TestDb::sqlite("one"));
}

/// PostgreSQL: the first server's named connections (the second waits 5 s for them to go).
#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn a_second_server_on_the_same_postgres_database_is_refused() {
    a_second_server_is_refused(&hrmap_e2e::TestDb::postgres("second_server"));
}

/// `hrmap-server serve` with `args`, expected to be refused at start: its stderr.
fn refused_start(db: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(hrmap_e2e::bin_path("hrmap-server"))
        .args(["serve", "--db", db])
        .args(["--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .args(args)
        .output()
        .unwrap();
    // 1: refused at start; 2: the options do not parse.
    assert!(matches!(out.status.code(), Some(1 | 2)), "{:?}", out.status);
    assert!(out.stdout.is_empty(), "it never became ready");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A cluster node needs PostgreSQL: on a SQLite file `--node-id` is refused with the reason,
/// and so is a node id that is not a plain name.
#[test]
fn a_cluster_node_on_sqlite_is_refused() {
    let db = hrmap_e2e::TestDb::sqlite("node");
    let err = refused_start(db.url(), &["--node-id", "n1", "--advertise", "127.0.0.1:1"]);
    assert!(err.contains("needs PostgreSQL"), "{err}");
    let err = refused_start(
        db.url(),
        &["--node-id", "n 1", "--advertise", "127.0.0.1:1"],
    );
    assert!(err.contains("node id 'n 1'"), "{err}");
    let err = refused_start(db.url(), &["--node-id", "n1"]);
    assert!(err.contains("--advertise"), "{err}");
}

/// On PostgreSQL, cluster nodes and a single server exclude each other, and a node id is
/// taken once; other node ids join.
#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn cluster_nodes_and_a_single_server_exclude_each_other() {
    let db = hrmap_e2e::TestDb::postgres("node_mix");
    let node = |id: &str| ["--node-id", id, "--advertise", "127.0.0.1:1"].map(str::to_owned);
    let n1 = ServerProcess::start_url(
        db.url(),
        "127.0.0.1:0",
        &node("n1").each_ref().map(|s| s.as_str()),
    );
    let err = refused_start(db.url(), &[]);
    assert!(
        err.contains("in use by another hrmap-server") && err.contains("node n1"),
        "{err}"
    );
    let err = refused_start(db.url(), &node("n1").each_ref().map(|s| s.as_str()));
    assert!(err.contains("node n1"), "{err}");
    let n2 = ServerProcess::start_url(
        db.url(),
        "127.0.0.1:0",
        &node("n2").each_ref().map(|s| s.as_str()),
    );
    let (status, body) = n2.http_get("/cluster");
    assert_eq!(status, 200);
    let body = String::from_utf8(body).unwrap();
    assert!(body.contains("\"n1\"") && body.contains("\"n2\""), "{body}");
    n1.terminate();
    n2.terminate();
    let single = ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    let err = refused_start(db.url(), &node("n3").each_ref().map(|s| s.as_str()));
    assert!(err.contains(&format!("pid {}", single.pid())), "{err}");
    let (status, _) = single.http_get("/cluster");
    assert_eq!(status, 404);
    single.terminate();
}
