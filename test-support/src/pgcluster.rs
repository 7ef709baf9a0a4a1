//! A PostgreSQL server of a test's own, to kill: `initdb` into a temp folder, `postgres` started
//! as a child process on a free loopback port (its socket in the same folder), SIGKILL and start
//! again on the same data. Uses the installed PostgreSQL 15 (`/usr/lib/postgresql/15/bin`, or
//! `HRMAP_PG_BINDIR`). As root, the server runs as the `postgres` user (PostgreSQL refuses root).

use std::os::unix::fs::chown;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::free_port;

/// A PostgreSQL server started by the test.
pub struct PgCluster {
    bindir: PathBuf,
    dir: tempfile::TempDir,
    port: u16,
    /// `(uid, gid)` to run as (None: as this process).
    user: Option<(u32, u32)>,
    child: Option<Child>,
}

impl PgCluster {
    /// `initdb` a fresh cluster in a temp folder and start it.
    pub fn start() -> Self {
        let bindir = std::env::var_os("HRMAP_PG_BINDIR").map_or_else(
            || PathBuf::from("/usr/lib/postgresql/15/bin"),
            PathBuf::from,
        );
        assert!(
            bindir.join("initdb").exists() && bindir.join("postgres").exists(),
            "PostgreSQL's initdb and postgres are not in {} (install PostgreSQL 15, or set \
             HRMAP_PG_BINDIR)",
            bindir.display()
        );
        let dir = tempfile::tempdir().expect("temp folder");
        let user = if is_root() {
            Some(postgres_ids())
        } else {
            None
        };
        if let Some((uid, gid)) = user {
            chown(dir.path(), Some(uid), Some(gid)).expect("chown the cluster's folder");
        }
        let port = free_port();
        let mut cluster = Self {
            bindir,
            dir,
            port,
            user,
            child: None,
        };
        let out = cluster
            .command("initdb")
            .args(["-D"])
            .arg(cluster.data())
            .args(["-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync"])
            .output()
            .expect("run initdb");
        assert!(
            out.status.success(),
            "initdb failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        cluster.restart();
        cluster
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(self.bindir.join(program));
        if let Some((uid, gid)) = self.user {
            c.uid(uid).gid(gid);
        }
        c
    }

    /// The URL of its `postgres` database.
    pub fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Starts the server on the cluster's data (after [`PgCluster::kill9`]: crash recovery) and
    /// waits until it accepts connections. Retries while the killed server's processes are
    /// still leaving.
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "the server is running");
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let log = std::fs::File::create(self.dir.path().join("server.log")).expect("log");
            let child = self
                .command("postgres")
                .arg("-D")
                .arg(self.data())
                .args(["-p", &self.port.to_string()])
                .arg("-k")
                .arg(self.dir.path())
                .args(["-c", "listen_addresses=127.0.0.1", "-c", "fsync=on"])
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("spawn postgres");
            self.child = Some(child);
            if self.wait_accepting(Duration::from_secs(30)) {
                return;
            }
            if let Some(mut c) = self.child.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
            assert!(
                Instant::now() < deadline,
                "postgres did not start: {}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Waits until the server accepts connections (false when it exited or `within` passed).
    fn wait_accepting(&mut self, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if let Some(c) = self.child.as_mut() {
                if c.try_wait().ok().flatten().is_some() {
                    return false;
                }
            }
            let ready = self
                .command("pg_isready")
                .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-q"])
                .status()
                .is_ok_and(|s| s.success());
            if ready {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    /// SIGKILL to the postmaster; returns once its backends are gone too (they exit when they
    /// notice their postmaster died).
    pub fn kill9(&mut self) {
        let mut child = self.child.take().expect("the server is running");
        let pid = child.id();
        child.kill().expect("SIGKILL postgres");
        let _ = child.wait();
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline && children_of(pid) > 0 {
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }

    /// The cluster's folder.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for PgCluster {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // No clean shutdown needed: the cluster is thrown away with its folder.
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Processes whose parent is `pid` (the killed postmaster's orphans are re-parented, so this
/// counts processes still naming the cluster's postmaster in their status).
fn children_of(pid: u32) -> usize {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return 0;
    };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| std::fs::read_to_string(e.path().join("stat")).ok())
        .filter(|stat| {
            // Field 4 (after the parenthesized name) is the parent pid.
            stat.rsplit_once(") ")
                .and_then(|(_, rest)| rest.split_whitespace().nth(1))
                .and_then(|p| p.parse::<u32>().ok())
                == Some(pid)
        })
        .count()
}

fn is_root() -> bool {
    // /proc/self/status: "Uid:\treal\teffective...".
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Uid:"))
                .and_then(|v| v.split_whitespace().nth(1).map(|e| e == "0"))
        })
        .unwrap_or(false)
}

/// The `postgres` user's uid and gid (from `/etc/passwd`).
fn postgres_ids() -> (u32, u32) {
    let passwd = std::fs::read_to_string("/etc/passwd").expect("/etc/passwd");
    passwd
        .lines()
        .find_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            if f.first() != Some(&"postgres") || f.len() < 4 {
                return None;
            }
            Some((f[2].parse().ok()?, f[3].parse().ok()?))
        })
        .expect("running as root needs a 'postgres' user to run PostgreSQL as")
}
