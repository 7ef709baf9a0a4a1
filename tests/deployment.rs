//! docker/: no container engine runs where the tests do, so the deployment's commands run
//! here as plain processes, taken from the files themselves:
//!
//! - the Dockerfile's ENTRYPOINT + CMD (on a temporary SQLite file for `/data`), then its
//!   HEALTHCHECK command, healthy while it serves and failing once it is gone; the image runs
//!   as a non-root user, `.dockerignore` keeps build outputs out, and the dependency layer's
//!   stand-ins make a workspace cargo loads;
//! - docker/compose.yaml's three nodes (on a fresh PostgreSQL database for its `postgres`
//!   service), each passing the compose health check, its `admin-token` tool, then a map made
//!   through one node, uploaded to through another and shown by the third's viewer.
//!
//! The compose file keeps every command as a JSON flow list, so this reads them without a
//! YAML parser.

use std::path::Path;
use std::process::Command;

use hrmap_e2e::auth::{assert_ok, hrmap_as};
use hrmap_e2e::{
    bin_path, free_port, http_get_with, random_raster, write_inputs, ServerProcess, TestDb,
};

fn docker_file(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The JSON list after `key` on a line (`CMD [...]`, `command: [...]`).
fn json_list(line: &str, key: &str) -> Option<Vec<String>> {
    let rest = line.trim_start().strip_prefix(key)?;
    serde_json::from_str(rest.trim()).ok()
}

/// `(service, command)` of every compose service with a `command:`.
fn compose_commands(compose: &str) -> Vec<(String, Vec<String>)> {
    let mut service = String::new();
    let mut out = Vec::new();
    let mut in_services = false;
    for line in compose.lines() {
        if line == "services:" {
            in_services = true;
            continue;
        }
        if in_services && line.starts_with("  ") && !line.starts_with("   ") && line.ends_with(':')
        {
            service = line.trim().trim_end_matches(':').to_owned();
        }
        if let Some(cmd) = json_list(line, "command:") {
            out.push((service.clone(), cmd));
        }
    }
    out
}

fn run_healthcheck(cmd: &[String]) -> std::process::Output {
    assert_eq!(cmd[0], "hrmap-server", "{cmd:?}");
    Command::new(bin_path("hrmap-server"))
        .args(&cmd[1..])
        .output()
        .unwrap()
}

/// Replaces every `from` in `args`.
fn subst(args: &[String], pairs: &[(&str, String)]) -> Vec<String> {
    args.iter()
        .map(|a| {
            let mut a = a.clone();
            for (from, to) in pairs {
                a = a.replace(from, to);
            }
            a
        })
        .collect()
}

#[test]
fn the_images_entrypoint_and_healthcheck_run_as_written() {
    let dockerfile = docker_file("docker/Dockerfile");
    let entrypoint = dockerfile
        .lines()
        .find_map(|l| json_list(l, "ENTRYPOINT"))
        .expect("ENTRYPOINT");
    let cmd = dockerfile
        .lines()
        .find_map(|l| {
            if l.starts_with("CMD") {
                json_list(l, "CMD")
            } else {
                None
            }
        })
        .expect("CMD");
    let health = dockerfile
        .lines()
        .skip_while(|l| !l.starts_with("HEALTHCHECK"))
        .find_map(|l| json_list(l, "CMD"))
        .expect("HEALTHCHECK ... CMD");
    assert_eq!(entrypoint, ["hrmap-server"]);
    assert!(
        dockerfile.lines().any(|l| l == "USER hrmap"),
        "runs as non-root"
    );
    assert!(dockerfile.contains("useradd --system --uid 10001"));
    let ignore = docker_file(".dockerignore");
    for out in ["target/", ".cache/", ".git/", "fuzz/target/"] {
        assert!(
            ignore.lines().any(|l| l == out),
            ".dockerignore keeps out {out}"
        );
    }

    let dir = tempfile::tempdir().unwrap();
    let (grpc, http) = (free_port(), free_port());
    let args = subst(
        &cmd,
        &[
            (
                "sqlite:///data/",
                format!("sqlite://{}/", dir.path().display()),
            ),
            ("0.0.0.0:50051", format!("127.0.0.1:{grpc}")),
            ("0.0.0.0:8080", format!("127.0.0.1:{http}")),
        ],
    );
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let server = ServerProcess::start_args(&args);
    assert!(dir.path().join("hrmap.db").exists());
    let health = subst(&health, &[("127.0.0.1:8080", format!("127.0.0.1:{http}"))]);
    let out = run_healthcheck(&health);
    assert_ok(&out, "healthcheck of the serving image");
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "ready");
    // The default command serves with --auth tokens: the listeners are public in a container.
    let (status, _) = server.http_get("/metrics");
    assert_eq!(status, 401);
    server.kill9();
    let out = run_healthcheck(&health);
    assert!(!out.status.success(), "healthcheck of a dead server passes");
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot connect"));

    // The dependency layer: the manifests Dockerfile copies, the stand-ins, and cargo loads it.
    let layer = dir.path().join("layer");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut copied = 0;
    for line in dockerfile
        .lines()
        .take_while(|l| !l.starts_with("COPY . ."))
    {
        let Some(rest) = line.strip_prefix("COPY ") else {
            continue;
        };
        if rest.starts_with("--from") {
            continue;
        }
        let parts: Vec<&str> = rest.split_whitespace().collect();
        let (dest, sources) = parts.split_last().unwrap();
        for src in sources {
            let to = if dest.ends_with('/') {
                layer.join(dest).join(Path::new(src).file_name().unwrap())
            } else {
                layer.join(src)
            };
            copy_tree(&root.join(src), &to);
            copied += 1;
        }
    }
    assert!(
        copied >= 8,
        "{copied} COPY sources before the sources' layer"
    );
    let metadata = || {
        Command::new(env!("CARGO"))
            .args([
                "metadata",
                "--format-version",
                "1",
                "--no-deps",
                "--locked",
                "--offline",
            ])
            .current_dir(&layer)
            .output()
            .unwrap()
    };
    assert!(
        !metadata().status.success(),
        "the manifests alone load: the stand-ins would not be needed"
    );
    let out = Command::new("sh")
        .arg("docker/stub-crates.sh")
        .current_dir(&layer)
        .output()
        .unwrap();
    assert_ok(&out, "stub-crates.sh");
    assert_ok(&metadata(), "cargo metadata on the dependency layer");
}

fn copy_tree(from: &Path, to: &Path) {
    if from.is_dir() {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            copy_tree(&e.path(), &to.join(e.file_name()));
        }
    } else {
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(from, to).unwrap_or_else(|e| panic!("{}: {e}", from.display()));
    }
}

#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn the_compose_files_nodes_serve_as_one_cluster() {
    let compose = docker_file("docker/compose.yaml");
    let commands = compose_commands(&compose);
    let nodes: Vec<&(String, Vec<String>)> = commands
        .iter()
        .filter(|(s, _)| s.starts_with("node"))
        .collect();
    assert_eq!(nodes.len(), 3, "{commands:?}");
    assert!(
        compose.contains("image: postgres:15")
            && compose.contains("pgdata:/var/lib/postgresql/data")
    );
    let health = compose
        .lines()
        .find_map(|l| {
            json_list(l, "test:").filter(|t| t.get(1).is_some_and(|c| c == "hrmap-server"))
        })
        .expect("the nodes' health check");
    assert_eq!(health[0], "CMD");
    // The database URL, with its password, comes from the environment: no command has it.
    let compose_db = compose
        .lines()
        .find_map(|l| l.trim().strip_prefix("HRMAP_DB: "))
        .expect("the nodes' HRMAP_DB")
        .to_owned();
    assert_eq!(compose_db, "postgres://hrmap:hrmap@postgres:5432/hrmap");
    assert!(
        commands
            .iter()
            .all(|(_, c)| !c.iter().any(|a| a.contains("postgres://"))),
        "a database URL on a command line: {commands:?}"
    );

    let db = TestDb::postgres("compose");
    let mut servers = Vec::new();
    for (name, cmd) in &nodes {
        let port = free_port();
        let args = subst(
            cmd,
            &[
                (&format!("{name}:50051"), format!("127.0.0.1:{port}")),
                ("0.0.0.0:50051", format!("127.0.0.1:{port}")),
                ("0.0.0.0:8080", "127.0.0.1:0".to_owned()),
            ],
        );
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let server = ServerProcess::start_args_env(&args, &[("HRMAP_DB", db.url())]);
        let check = subst(&health[1..], &[("127.0.0.1:8080", server.http.to_string())]);
        assert_ok(&run_healthcheck(&check), &format!("{name}'s health check"));
        servers.push(server);
    }
    let (_, token_cmd) = commands
        .iter()
        .find(|(s, _)| s == "admin-token")
        .expect("the admin-token tool");
    let out = Command::new(bin_path("hrmap-server"))
        .args(token_cmd)
        .env("HRMAP_DB", db.url())
        .output()
        .unwrap();
    assert_ok(&out, "admin-token");
    let admin = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap()
        .trim()
        .to_owned();
    let vehicle_args = [
        "token",
        "create",
        "--db",
        db.url(),
        "--role",
        "vehicle",
        "--vehicle-id",
        "car-7",
    ];
    let out = Command::new(bin_path("hrmap-server"))
        .args(vehicle_args)
        .output()
        .unwrap();
    assert_ok(&out, "a vehicle token");
    let vehicle = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap()
        .trim()
        .to_owned();

    // A map through node1, uploads through node2, the viewer of node3.
    let out = hrmap_as(
        Some(&admin),
        &[
            "map",
            "create",
            "--server",
            &servers[0].url(),
            "--name",
            "city",
            "--policy",
            "paper",
        ],
    );
    assert_ok(&out, "create through node1");
    let dir = tempfile::tempdir().unwrap();
    let poses: Vec<_> = (0..4)
        .map(|i| hrmap_core::Pose2::new(10.0 * i as f64, 5.0, 0.2).unwrap())
        .collect();
    let rasters: Vec<_> = (0..4).map(|s| random_raster(s, 200)).collect();
    let (p, r) = write_inputs(dir.path(), &poses, &rasters);
    let out = hrmap_as(
        Some(&vehicle),
        &[
            "upload",
            "--upload-strategy",
            "every-frame",
            "--server",
            &servers[1].url(),
            "--map",
            "city",
            "--vehicle-id",
            "car-7",
            "--poses",
            p.to_str().unwrap(),
            "--rasters",
            r.to_str().unwrap(),
        ],
    );
    assert_ok(&out, "upload through node2");
    let cookie = format!("Cookie: hrmap_token={admin}");
    let (status, index) = http_get_with(servers[2].http, "/", &[&cookie]);
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&index).contains("/view/city"));
    let (status, live) = http_get_with(servers[2].http, "/maps/city/live.json", &[&cookie]);
    assert_eq!(status, 200);
    let live: serde_json::Value = serde_json::from_slice(&live).unwrap();
    assert!(!live["tiles"].as_array().unwrap().is_empty(), "{live}");
    assert_eq!(live["uploads"].as_array().unwrap().len(), 4, "{live}");
    assert_eq!(live["uploads"][0]["vehicle_id"], "car-7");
}
