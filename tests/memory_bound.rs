//! The tile bound holds the process's memory, not only its tile count: a real `hrmap-server`
//! under `--tile-memory-mb` takes `hrmap loadtest`'s scattered uploads over a 20 km square
//! (many more tiles than the bound), and its peak RSS (`VmHWM`, the queues' decoded masks and
//! the allocator's retention included) stays within [`ALLOWED`] times the bound: on SQLite,
//! after a `kill -9` and a restart that replays the log, and as a PostgreSQL cluster node.

use std::sync::Mutex;
use std::time::Duration;

use hrmap_e2e::{bin_path, ServerProcess, TestDb};

/// The bound of these runs, MiB (a tile is 192 KiB: 1,024 tiles).
const BOUND_MB: u64 = 192;

/// RSS may exceed the bound by this factor (docs/operations.md, "Memory").
const ALLOWED: f64 = 1.5;

/// Held by each test for its whole run: the two measure one process's memory under a load
/// sized for this 2-core machine, and run in parallel they starved each other's server into a
/// backlog of queued uploads (and each other's load tool into unacknowledged uploads).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// `VmHWM` (peak RSS) and `VmRSS` of process `pid`, MiB.
fn rss_mib(pid: u32) -> (f64, f64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
    let kib = |name: &str| -> f64 {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .unwrap_or_else(|| panic!("no {name} in /proc/{pid}/status"))
    };
    (kib("VmHWM:") / 1024.0, kib("VmRSS:") / 1024.0)
}

/// Scattered uploads for `secs` seconds: 2,000 vehicles on 1,024 routes over 20 km x 20 km.
fn scattered_load(server: &ServerProcess, secs: u32) {
    let out = tempfile::tempdir().unwrap();
    let output = std::process::Command::new(bin_path("hrmap"))
        .args(["loadtest", "--server", &server.url(), "--map", "rss"])
        .args([
            "--vehicles",
            "2000",
            "--routes",
            "1024",
            "--area-m",
            "20000",
        ])
        .args([
            "--rate",
            "400",
            "--duration-s",
            &secs.to_string(),
            "--warmup-s",
            "1",
        ])
        .args(["--quiet", "--verify", "--out"])
        .arg(out.path())
        .output()
        .expect("run hrmap loadtest");
    assert!(
        output.status.success(),
        "hrmap loadtest failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Checks the bound after a load: the tiles outgrew it, memory holds at most the bound's
/// tiles, and peak RSS is within [`ALLOWED`] of it.
fn check_bound(server: &ServerProcess, what: &str) {
    let max_tiles = (BOUND_MB << 20) / (192 << 10);
    let tiles = server.metric("hrmap_tiles");
    let resident = server.metric("hrmap_tiles_in_memory");
    let (peak, now) = rss_mib(server.pid());
    eprintln!(
        "{what}: {tiles} tiles, {resident} in memory (bound {max_tiles}); RSS {now:.0} MiB, \
         peak {peak:.0} MiB (bound {BOUND_MB} MiB); the server's warnings:\n{}",
        server.stderr_lines().join("\n")
    );
    assert!(
        tiles > 1.5 * max_tiles as f64,
        "{what}: the load reached only {tiles} tiles: it must outgrow the bound of {max_tiles}"
    );
    assert!(
        resident <= max_tiles as f64,
        "{what}: {resident} tiles in memory over the bound of {max_tiles}"
    );
    assert!(
        peak <= ALLOWED * BOUND_MB as f64,
        "{what}: peak RSS {peak:.0} MiB is over {ALLOWED} x the {BOUND_MB} MiB bound"
    );
}

#[test]
fn rss_stays_within_the_bound_under_scattered_load_and_after_a_restart() {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let db = TestDb::sqlite("memory-bound");
    let bound = BOUND_MB.to_string();
    let args = ["--tile-memory-mb", bound.as_str()];
    let server = ServerProcess::start_url(db.url(), "127.0.0.1:0", &args);
    scattered_load(&server, 12);
    check_bound(&server, "live");
    server.kill9();
    // The restart replays every upload after the last checkpoint, under the bound.
    let server = ServerProcess::start_url(db.url(), "127.0.0.1:0", &args);
    std::thread::sleep(Duration::from_millis(500));
    let (peak, _) = rss_mib(server.pid());
    assert!(
        peak <= ALLOWED * BOUND_MB as f64,
        "restart: peak RSS {peak:.0} MiB over {ALLOWED} x {BOUND_MB} MiB"
    );
    scattered_load(&server, 6);
    check_bound(&server, "after a restart");
}

#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "needs PostgreSQL: set HRMAP_TEST_POSTGRES_URL when building the tests"
)]
fn a_cluster_node_bounds_the_tiles_of_its_buckets() {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let db = TestDb::postgres("memory-bound-node");
    let bound = BOUND_MB.to_string();
    let node = ServerProcess::start_node(db.url(), "n1", &["--tile-memory-mb", bound.as_str()]);
    scattered_load(&node, 12);
    check_bound(&node, "cluster node");
}
