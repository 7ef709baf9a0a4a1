//! A map server started for one command (`hrmap replay --server local`): the `hrmap-server`
//! executable beside this one (or `$HRMAP_SERVER`, or on `PATH`), on loopback port 0, with
//! its database in a fresh temporary folder unless a URL is given; stopped (SIGKILL, then
//! waited for) and its temporary folder removed when dropped. Acknowledged uploads are
//! durable in the database, so stopping it loses nothing that a kept `--db` holds.

use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use crate::error::{CliError, Result};

/// How long the server may take to print its ready line.
const READY_TIMEOUT: Duration = Duration::from_secs(60);

/// A running child server.
pub struct LocalServer {
    child: Child,
    url: String,
    temp_dir: Option<PathBuf>,
}

fn server_executable() -> PathBuf {
    if let Some(p) = std::env::var_os("HRMAP_SERVER") {
        return PathBuf::from(p);
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.join("hrmap-server")));
    match beside {
        Some(p) if p.is_file() => p,
        _ => PathBuf::from("hrmap-server"),
    }
}

impl LocalServer {
    /// Starts the server on `db` (a database URL; none: SQLite in a temporary folder) and
    /// waits for it to be ready.
    pub fn start(db: Option<&str>) -> Result<Self> {
        let temp_dir = match db {
            Some(_) => None,
            None => {
                let nanos = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos());
                let dir = std::env::temp_dir()
                    .join(format!("hrmap-local-{}-{nanos}", std::process::id()));
                std::fs::create_dir_all(&dir).map_err(|source| CliError::Io {
                    path: dir.display().to_string(),
                    source,
                })?;
                Some(dir)
            }
        };
        let db_url = match (db, &temp_dir) {
            (Some(url), _) => url.to_owned(),
            (None, Some(dir)) => format!("sqlite://{}", dir.join("map.db").display()),
            (None, None) => unreachable!("a temporary folder exists without --db"),
        };
        let exe = server_executable();
        let spawned = Command::new(&exe)
            .args(["serve", "--db", &db_url])
            .args(["--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn();
        let mut child = match spawned {
            Ok(c) => c,
            Err(e) => {
                if let Some(dir) = &temp_dir {
                    let _ = std::fs::remove_dir_all(dir);
                }
                return Err(CliError::Config(format!(
                    "cannot start {} ({e}): build it (cargo build -p hrmap-server) or set HRMAP_SERVER",
                    exe.display()
                )));
            }
        };
        let stdout = child.stdout.take().expect("piped stdout");
        let mut stderr = child.stderr.take().expect("piped stderr");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let (err_tx, err_rx) = mpsc::channel();
        std::thread::spawn(move || {
            // Kept until the server exits; only read when it fails to start.
            let mut text = String::new();
            let _ = stderr.read_to_string(&mut text);
            let _ = err_tx.send(text);
        });
        let mut server = Self {
            child,
            url: String::new(),
            temp_dir,
        };
        let line = rx.recv_timeout(READY_TIMEOUT).map_err(|_| {
            let _ = server.child.kill();
            let _ = server.child.wait();
            let err = err_rx
                .recv_timeout(Duration::from_secs(1))
                .unwrap_or_default();
            CliError::Config(format!(
                "{} did not become ready: {}",
                exe.display(),
                err.trim()
            ))
        })?;
        let grpc = line
            .split_whitespace()
            .find_map(|f| f.strip_prefix("grpc="))
            .ok_or_else(|| CliError::LocalServer(format!("unexpected ready line '{line}'")))?;
        server.url = format!("http://{grpc}");
        Ok(server)
    }

    /// Its gRPC URL.
    pub fn url(&self) -> &str {
        &self.url
    }
}

impl Drop for LocalServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(dir) = &self.temp_dir {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}
