//! Helpers for the end-to-end tests: find the built binaries, start a real `hrmap-server`
//! process on loopback port 0, wait until it is ready, run `hrmap` CLI commands, stop or
//! `kill -9` the server.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use hrmap_core::{LocalRaster, Pose2, LOCAL_COLS, LOCAL_ROWS};

pub mod auth;
mod browser;
mod replay;
pub use browser::Browser;
pub use hrmap_test_support::{
    both_backends, connect_with_map, free_port, http, testdb, PgCluster, TestDb, Tmpfs,
};
pub use replay::{
    replay, replay_defaults, replay_defaults_ok, replay_ok, test_data, CORRELATED_NOISE,
};

/// Path of a binary of this workspace, built by `cargo test --workspace`.
pub fn bin_path(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target directory");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace` so the binaries are built",
        path.display()
    );
    path
}

/// A running `hrmap-server` process.
pub struct ServerProcess {
    child: Child,
    /// gRPC address.
    pub grpc: SocketAddr,
    /// HTTP address.
    pub http: SocketAddr,
    /// Everything it printed on stderr, collected by a thread.
    stderr: mpsc::Receiver<String>,
}

impl ServerProcess {
    /// Starts a server on `db` (a file path) with loopback port 0 for both listeners and waits
    /// for its ready line.
    pub fn start(db: &Path, extra: &[&str]) -> Self {
        Self::start_on(db, "127.0.0.1:0", extra)
    }

    /// Starts a server on `db` with gRPC on `grpc` (e.g. the address of a server that was
    /// killed, to restart it where its clients look for it) and HTTP on port 0.
    pub fn start_on(db: &Path, grpc: &str, extra: &[&str]) -> Self {
        Self::start_url(&format!("sqlite://{}", db.display()), grpc, extra)
    }

    /// Starts a server on the database URL `db` (`sqlite://...` or `postgres://...`) with gRPC
    /// on `grpc` and HTTP on port 0.
    pub fn start_url(db: &str, grpc: &str, extra: &[&str]) -> Self {
        let mut args = vec!["serve", "--db", db, "--grpc", grpc, "--http", "127.0.0.1:0"];
        args.extend_from_slice(extra);
        Self::start_args(&args)
    }

    /// Starts `hrmap-server ARGS` (a whole `serve` command line) and waits for its ready line.
    pub fn start_args(args: &[&str]) -> Self {
        Self::start_args_env(args, &[])
    }

    /// [`ServerProcess::start_args`] with the environment variables `env` set.
    pub fn start_args_env(args: &[&str], env: &[(&str, &str)]) -> Self {
        let mut child = Command::new(bin_path("hrmap-server"))
            .args(args)
            .envs(env.iter().copied())
            // HRMAP_TEST_SERVER_LOG (a RUST_LOG filter) shows more of the servers' logs.
            .env(
                "RUST_LOG",
                std::env::var("HRMAP_TEST_SERVER_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn hrmap-server");
        let stdout = child.stdout.take().expect("stdout");
        let stderr = child.stderr.take().expect("stderr");
        let (err_tx, err_rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = err_tx.send(line);
            }
        });
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| {
                let errs: Vec<String> = err_rx.try_iter().collect();
                panic!("hrmap-server did not become ready: {}", errs.join("\n"))
            });
        let field = |name: &str| -> SocketAddr {
            line.split_whitespace()
                .find_map(|f| f.strip_prefix(name))
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no {name} in ready line '{line}'"))
        };
        let (grpc, http) = (field("grpc="), field("http="));
        Self {
            child,
            grpc,
            http,
            stderr: err_rx,
        }
    }

    /// Starts a cluster node `id` on the PostgreSQL URL `db`: gRPC on a free loopback port it
    /// also advertises, HTTP on port 0, then `extra`.
    pub fn start_node(db: &str, id: &str, extra: &[&str]) -> Self {
        let addr = format!("127.0.0.1:{}", free_port());
        let mut args = vec!["--node-id", id, "--advertise", &addr];
        args.extend_from_slice(extra);
        Self::start_url(db, &addr, &args)
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The gRPC URL, `http://127.0.0.1:PORT`.
    pub fn url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// `kill -9`: no chance to flush or checkpoint.
    pub fn kill9(mut self) {
        self.child.kill().expect("SIGKILL");
        let _ = self.child.wait();
    }

    /// SIGTERM and wait for a clean exit.
    pub fn terminate(mut self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill -TERM");
        assert!(status.success());
        let exit = self.child.wait().expect("wait for hrmap-server");
        let errs: Vec<String> = self.stderr.try_iter().collect();
        assert!(
            exit.success(),
            "hrmap-server exited with {exit}: {}",
            errs.join("\n")
        );
    }

    /// SIGTERM, then waits at most `within` for the exit: `(status, time to exit)`. Panics (after
    /// a kill -9) if the process is still running then.
    pub fn terminate_within(mut self, within: Duration) -> (std::process::ExitStatus, Duration) {
        let started = std::time::Instant::now();
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill -TERM");
        assert!(status.success());
        loop {
            if let Some(exit) = self.child.try_wait().expect("wait for hrmap-server") {
                return (exit, started.elapsed());
            }
            if started.elapsed() > within {
                let _ = self.child.kill();
                panic!("hrmap-server still running {within:?} after SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Lines the server printed on stderr so far.
    pub fn stderr_lines(&self) -> Vec<String> {
        self.stderr.try_iter().collect()
    }

    /// A plain HTTP/1.1 GET on the server's HTTP port: `(status, body)`.
    pub fn http_get(&self, path: &str) -> (u16, Vec<u8>) {
        http_get(self.http, path)
    }

    /// A value of the server's `/metrics`: `series` with its labels
    /// (`hrmap_connections{listener="grpc"}`) is that series; a bare metric name is the sum of
    /// its series over their labels. Panics when no series matches.
    pub fn metric(&self, series: &str) -> f64 {
        let (status, body) = self.http_get("/metrics");
        assert_eq!(status, 200, "/metrics");
        let text = String::from_utf8_lossy(&body).into_owned();
        let values: Vec<f64> = text
            .lines()
            .filter_map(|line| {
                let (name, value) = line.rsplit_once(' ')?;
                let bare = name.split('{').next()?;
                (name == series || (!series.contains('{') && bare == series))
                    .then(|| value.parse().ok())?
            })
            .collect();
        assert!(!values.is_empty(), "no {series} in /metrics");
        values.iter().sum()
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `GET http://ADDR/PATH`: `(status, body)` (panics when the server cannot be reached).
pub fn http_get(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    http_get_with(addr, path, &[])
}

/// [`http_get`] with extra header lines (`"Cookie: a=b"`).
pub fn http_get_with(addr: SocketAddr, path: &str, headers: &[&str]) -> (u16, Vec<u8>) {
    let headers: Vec<(&str, &str)> = headers
        .iter()
        .map(|h| {
            let (name, value) = h.split_once(':').expect("a header line `Name: value`");
            (name.trim(), value.trim())
        })
        .collect();
    http::get(&format!("http://{addr}{path}"), &headers)
        .unwrap_or_else(|e| panic!("GET http://{addr}{path}: {e}"))
}

/// Fails the calling test unless ONNX Runtime's library is set (`scripts/test` sets it): a test
/// that needs it never passes without running.
pub fn require_onnx_runtime() {
    assert!(
        std::env::var_os("ORT_DYLIB_PATH").is_some(),
        "ORT_DYLIB_PATH is not set: export ORT_DYLIB_PATH=$(scripts/ort-lib)"
    );
}

/// A two-worker multi-threaded runtime for tests that drive vehicles (the machine's cores).
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime")
}

/// The Rust client's priors at `pose` in `map` of the server at `url` (a fresh cache, one
/// refresh), with the map's stored uploads: what the C ABI and the ROS 2 bridge are compared
/// with.
pub fn rust_priors(url: &str, map: &str, pose: Pose2) -> (hrmap_core::Priors, u64) {
    use hrmap_client::cache::{CacheConfig, TileCache};
    runtime().block_on(async {
        let mut conn = hrmap_client::MapConnection::builder(url)
            .connect()
            .await
            .expect("connect to the test server");
        let info = conn.get_map(map).await.expect("the map");
        let mut cache = TileCache::new(CacheConfig::default()).expect("a tile cache");
        cache.add_map(map, info.policy);
        cache
            .refresh(&mut conn, map, &pose)
            .await
            .expect("refresh the tiles");
        let mut priors = hrmap_core::Priors::new(hrmap_core::QUERY_CELLS).expect("priors");
        cache
            .priors_into(map, &pose, &mut priors)
            .expect("priors at the pose");
        (priors, info.uploads)
    })
}

/// Runs the `hrmap` CLI.
pub fn hrmap(args: &[&str]) -> Output {
    Command::new(bin_path("hrmap"))
        .args(args)
        .output()
        .expect("run hrmap")
}

/// Runs the `hrmap` CLI and asserts success; returns stdout.
pub fn hrmap_ok(args: &[&str]) -> String {
    let out = hrmap(args);
    assert!(
        out.status.success(),
        "hrmap {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// A deterministic pseudo-random raster with about `per_mille` / 1000 of its pixels set.
pub use hrmap_core::testing::pseudo_random_raster as random_raster;

/// Writes `poses.csv` (`x,y,yaw`) and `rasters.npy` (`[N,3,200,100]` uint8) into `dir`.
pub fn write_inputs(dir: &Path, poses: &[Pose2], rasters: &[LocalRaster]) -> (PathBuf, PathBuf) {
    let poses_path = dir.join("poses.csv");
    let mut csv = String::from("x,y,yaw\n");
    for p in poses {
        // `{:?}` prints the shortest text that parses back to the same f64.
        csv.push_str(&format!("{:?},{:?},{:?}\n", p.x_m, p.y_m, p.yaw_rad));
    }
    std::fs::write(&poses_path, csv).unwrap();
    let rasters_path = dir.join("rasters.npy");
    let data: Vec<u8> = rasters.iter().flat_map(|r| r.as_slice().to_vec()).collect();
    std::fs::write(
        &rasters_path,
        hrmap_cli::formats::npy::encode(
            &[rasters.len(), 3, LOCAL_ROWS, LOCAL_COLS],
            hrmap_cli::formats::npy::Dtype::U8,
            &data,
        ),
    )
    .unwrap();
    (poses_path, rasters_path)
}

/// Reads a uint8 `.npy` file: `(shape, data)`.
pub fn read_npy(path: &Path) -> (Vec<usize>, Vec<u8>) {
    let a = hrmap_cli::formats::npy::read(path).expect("read .npy");
    (a.shape, a.data)
}
