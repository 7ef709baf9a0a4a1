//! `hrmap loadtest` against real `hrmap-server` processes: the report's fields and a passing
//! loss check, the loss check failing on a map whose count disagrees (two servers that are not
//! a cluster, each holding only its share), and open-loop latency showing a server paused by
//! SIGSTOP instead of hiding it.

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use hrmap_e2e::{bin_path, ServerProcess};

fn loadtest(args: &[&str]) -> Output {
    Command::new(bin_path("hrmap"))
        .arg("loadtest")
        .args(args)
        .arg("--quiet")
        .output()
        .expect("run hrmap loadtest")
}

fn report(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}

fn u64_at(v: &serde_json::Value, path: &[&str]) -> u64 {
    let mut at = v;
    for p in path {
        at = &at[*p];
    }
    at.as_u64()
        .unwrap_or_else(|| panic!("{} is not a count in {v}", path.join(".")))
}

fn f64_at(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut at = v;
    for p in path {
        at = &at[*p];
    }
    at.as_f64()
        .unwrap_or_else(|| panic!("{} is not a number in {v}", path.join(".")))
}

/// Uploads the server has applied, from its metrics.
fn accepted(server: &ServerProcess) -> u64 {
    let (_, body) = server.http_get("/metrics");
    String::from_utf8_lossy(&body)
        .lines()
        .find_map(|l| l.strip_prefix("hrmap_uploads_total{result=\"accepted\"} "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0)
}

#[test]
fn the_report_has_its_fields_and_nothing_acknowledged_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("a.db"), &[]);
    let out_dir = dir.path().join("out");
    let out = loadtest(&[
        "--server",
        &server.url(),
        "--map",
        "lt",
        "--vehicles",
        "8",
        "--rate",
        "200",
        "--duration-s",
        "2",
        "--warmup-s",
        "0.5",
        "--reads-per-upload",
        "0.5",
        "--verify",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let r = report(&out_dir);
    for key in ["sent", "acked", "duplicates", "failed", "rejected", "lost"] {
        u64_at(&r, &["uploads", key]);
    }
    for key in ["p50", "p90", "p99", "p999", "max"] {
        assert!(f64_at(&r, &["latency_ms", key]) > 0.0, "latency_ms.{key}");
    }
    let sent = u64_at(&r, &["uploads", "sent"]);
    // 200 a second for 2 s, give or take the schedule's ends.
    assert!((380..=400).contains(&sent), "{sent} sent");
    let settled = u64_at(&r, &["uploads", "acked"]) + u64_at(&r, &["uploads", "resent_acked"]);
    assert_eq!(settled, sent, "every upload acknowledged");
    assert_eq!(u64_at(&r, &["server_uploads_applied"]), sent);
    assert_eq!(u64_at(&r, &["uploads", "lost"]), 0);
    assert!(f64_at(&r, &["throughput_per_s"]) > 0.0);
    assert!(u64_at(&r, &["reads", "count"]) > 0);
    assert!(u64_at(&r, &["verify", "checked"]) > 0);
    assert_eq!(u64_at(&r, &["verify", "failed"]), 0);
    assert_eq!(r["passed"], true);
    let png = std::fs::read(out_dir.join("latency.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A second run on the same map counts only its own uploads.
    let again = loadtest(&[
        "--server",
        &server.url(),
        "--map",
        "lt",
        "--vehicles",
        "2",
        "--rate",
        "50",
        "--duration-s",
        "1",
        "--warmup-s",
        "0",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(again.status.success());
    let r = report(&out_dir);
    assert_eq!(
        u64_at(&r, &["server_uploads_applied"]),
        u64_at(&r, &["uploads", "sent"])
    );
    server.terminate();
}

#[test]
fn the_loss_check_fails_on_a_map_whose_count_disagrees() {
    // Two servers that are not a cluster: each applies only the uploads sent to it, so the
    // first one's count misses the second one's share.
    let dir = tempfile::tempdir().unwrap();
    let a = ServerProcess::start(&dir.path().join("a.db"), &[]);
    let b = ServerProcess::start(&dir.path().join("b.db"), &[]);
    let out_dir = dir.path().join("out");
    let servers = format!("{},{}", a.url(), b.url());
    let out = loadtest(&[
        "--server",
        &servers,
        "--map",
        "split",
        "--vehicles",
        "4",
        "--rate",
        "100",
        "--duration-s",
        "1",
        "--warmup-s",
        "0",
        "--connections",
        "1",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        !out.status.success(),
        "the loss check passed on a split map"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("loss check failed"), "{stderr}");
    let r = report(&out_dir);
    let (sent, applied) = (
        u64_at(&r, &["uploads", "sent"]),
        u64_at(&r, &["server_uploads_applied"]),
    );
    assert!(sent > 0 && applied < sent, "{applied} of {sent}");
    assert_eq!(u64_at(&r, &["uploads", "lost"]), sent - applied);
    assert_eq!(r["passed"], false);
    // Bad input is refused before anything is sent.
    let bad = loadtest(&["--server", &a.url(), "--map", "x", "--rate", "-1"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--rate"));
    a.terminate();
    b.terminate();
}

#[test]
fn open_loop_latency_shows_a_paused_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("p.db"), &[]);
    let out_dir = dir.path().join("out");
    let url = server.url();
    let out_arg = out_dir.to_str().unwrap().to_owned();
    let run = std::thread::spawn(move || {
        loadtest(&[
            "--server",
            &url,
            "--map",
            "paused",
            "--vehicles",
            "10",
            "--rate",
            "100",
            "--duration-s",
            "5",
            "--warmup-s",
            "0",
            "--out",
            &out_arg,
        ])
    });
    // Pause the server for one second once the uploads flow (the tool first rasterizes its
    // routes).
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while accepted(&server) < 20 {
        assert!(std::time::Instant::now() < deadline, "no uploads arrived");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    let pid = server.pid().to_string();
    let signal = |s: &str| {
        assert!(Command::new("kill")
            .args([s, &pid])
            .status()
            .unwrap()
            .success())
    };
    signal("-STOP");
    std::thread::sleep(Duration::from_secs(1));
    signal("-CONT");
    let out = run.join().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = report(&out_dir);
    // About 100 uploads were scheduled during the pause: each waited from its scheduled time
    // to the end of the pause, up to a second: a fifth of the run's 500.
    let (p90, p99, max) = (
        f64_at(&r, &["latency_ms", "p90"]),
        f64_at(&r, &["latency_ms", "p99"]),
        f64_at(&r, &["latency_ms", "max"]),
    );
    assert!(max >= 900.0, "max {max} ms");
    assert!(p99 >= 700.0, "p99 {p99} ms");
    assert!(p90 >= 100.0, "p90 {p90} ms");
    assert_eq!(u64_at(&r, &["uploads", "lost"]), 0);
    server.terminate();
}

#[test]
fn compact_vehicles_drive_at_their_speed_and_the_server_cpu_is_charged_per_vehicle_km() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("a.db"), &[]);
    let out_dir = dir.path().join("out");
    let metrics = format!("http://{}", server.http);
    let out = loadtest(&[
        "--server",
        &server.url(),
        "--map",
        "lt",
        "--vehicles",
        "8",
        "--upload-strategy",
        "compact",
        "--compact-fusion",
        "vote",
        "--speed-mps",
        "100",
        "--compact-every-m",
        "100",
        "--duration-s",
        "6",
        "--warmup-s",
        "1",
        "--metrics",
        &metrics,
        "--verify",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let r = report(&out_dir);
    assert_eq!(r["upload_strategy"], "compact");
    assert_eq!(r["compact_fusion"], "vote");
    assert_eq!(f64_at(&r, &["speed_mps"]), 100.0);
    // 8 vehicles at 100 m/s for the 5 s after the warm-up: 4.0 km, give or take the
    // schedule's ends (the CPU too is the servers' after the warm-up).
    let km = f64_at(&r, &["vehicle_km"]);
    assert!((3.8..=4.01).contains(&km), "{km} vehicle-km");
    // An upload every 100 m (200 m by default) over the 600 m each drives: about 48 (24 at
    // the default), each acknowledged and applied.
    let sent = u64_at(&r, &["uploads", "sent"]);
    assert!((36..=60).contains(&sent), "{sent} compact uploads");
    let settled = u64_at(&r, &["uploads", "acked"]) + u64_at(&r, &["uploads", "resent_acked"]);
    assert_eq!(settled, sent, "every upload acknowledged");
    assert_eq!(u64_at(&r, &["server_uploads_applied"]), sent);
    assert!(u64_at(&r, &["verify", "checked"]) > 0);
    assert_eq!(u64_at(&r, &["verify", "failed"]), 0);
    assert_eq!(r["passed"], true);
    // The payloads are the library's format 3 updates: far smaller than 200 frames' rasters.
    let payload = f64_at(&r, &["payload_bytes_mean"]);
    assert!(
        payload > 100.0 && payload < 200_000.0,
        "{payload} bytes per upload"
    );
    let cpu_s = f64_at(&r, &["server_cpu_s"]);
    assert!(cpu_s > 0.0, "{cpu_s} s of server CPU");
    let per_km = f64_at(&r, &["server_cpu_ms_per_vehicle_km"]);
    assert!((per_km - cpu_s * 1000.0 / km).abs() < 1e-6 * per_km.max(1.0));
    let per_core = f64_at(&r, &["vehicles_per_server_core"]);
    assert!((per_core - 1e6 / (per_km * 100.0)).abs() < 1e-6 * per_core);
    // The metric the CPU figure comes from.
    let (_, body) = server.http_get("/metrics");
    assert!(String::from_utf8_lossy(&body).contains("process_cpu_seconds_total "));
    server.terminate();
}

#[test]
fn bad_strategies_speeds_and_metrics_are_refused_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("a.db"), &[]);
    let url = server.url();
    let cases: &[(&[&str], &str)] = &[
        (
            &["--upload-strategy", "sometimes"],
            "--upload-strategy sometimes",
        ),
        (&["--upload-strategy", "compact"], "need --speed-mps"),
        (
            &[
                "--upload-strategy",
                "compact",
                "--speed-mps",
                "10",
                "--compact-fusion",
                "loud",
            ],
            "--compact-fusion loud",
        ),
        (
            &["--compact-fusion", "vote"],
            "goes with --upload-strategy compact",
        ),
        (&["--speed-mps", "0"], "--speed-mps 0"),
        (&["--speed-mps", "-3"], "--speed-mps -3"),
        (&["--speed-mps", "NaN"], "--speed-mps NaN"),
        (&["--speed-mps", "1000"], "--speed-mps 1000"),
        (&["--speed-mps", "10", "--mode", "closed"], "--mode open"),
        (&["--metrics", "127.0.0.1:80"], "expected http://HOST:PORT"),
        (
            &["--compact-every-m", "500"],
            "--compact-every-m goes with --upload-strategy compact",
        ),
        (
            &[
                "--upload-strategy",
                "compact",
                "--speed-mps",
                "10",
                "--compact-every-m",
                "0",
            ],
            "--compact-every-m 0 is outside",
        ),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["--server", &url, "--map", "bad", "--duration-s", "2"];
        args.extend_from_slice(extra);
        let out = loadtest(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{extra:?} was accepted");
        assert!(stderr.contains(needle), "{extra:?}: {stderr}");
    }
    assert_eq!(accepted(&server), 0, "nothing was uploaded");
    server.terminate();
}
