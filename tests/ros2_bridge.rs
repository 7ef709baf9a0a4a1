//! The ROS 2 bridge (`hrmap-ros2`) on loopback against a real `hrmap-server`, with an
//! independent DDS implementation as the other participant: CycloneDDS's Python binding
//! (`tests/ros2/participant.py`, `HRMAP_DDS_PYTHON` from `scripts/dds-env`) publishes a pose
//! and a perception image, and receives the `OccupancyGrid`s, whose cells and placement must
//! equal the priors the Rust client reads at that pose; the server must hold the upload. Bad
//! arguments are refused before anything starts.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hrmap_core::{Pose2, CHANNEL_NAMES, LOCAL_COLS, LOCAL_ROWS};
use hrmap_e2e::{bin_path, ServerProcess, TestDb};

fn dds_python() -> String {
    std::env::var("HRMAP_DDS_PYTHON").unwrap_or_else(|_| {
        panic!(
            "HRMAP_DDS_PYTHON is not set: point it at the DDS test environment's Python \
             (HRMAP_DDS_PYTHON=$(scripts/dds-env); scripts/test sets it)"
        )
    })
}

async fn connect(url: &str) -> hrmap_client::MapConnection {
    hrmap_client::MapConnection::builder(url)
        .connect()
        .await
        .unwrap()
}

/// CycloneDDS's settings for the test: the loopback interface, no multicast, and discovery by
/// unicast to 127.0.0.1.
const CYCLONE_LOOPBACK: &str = "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
    <NetworkInterface name=\"lo\"/></Interfaces><AllowMulticast>false</AllowMulticast>\
    </General><Discovery><ParticipantIndex>auto</ParticipantIndex><Peers>\
    <Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>";

fn bridge(url: &str, domain: u16, extra: &[&str]) -> Command {
    let mut c = Command::new(bin_path("hrmap-ros2"));
    c.args(["--server", url, "--map", "ros", "--vehicle-id", "ros-car"])
        .args(["--domain-id", &domain.to_string()])
        .args(extra)
        .env("RUST_LOG", "warn");
    c
}

#[test]
fn a_cyclonedds_participant_gets_the_rust_clients_priors_as_occupancy_grids() {
    round_trip("pose", "pose-stamped");
}

#[test]
fn odometry_poses_work_the_same() {
    round_trip("odometry", "odometry");
}

/// The participant sends `sends` poses (`pose` or `odometry`) to a bridge started with
/// `--pose-type pose_type`.
fn round_trip(sends: &str, pose_type: &str) {
    let python = dds_python();
    let db = TestDb::sqlite("ros2");
    let server = ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    hrmap_e2e::runtime().block_on(async {
        connect(&server.url())
            .await
            .admin()
            .create_map_default("ros", hrmap_core::PolicyKind::Paper)
            .await
            .unwrap();
    });
    // A divider 1.65 m left of the ego and a boundary 6.15 m right, the whole window long.
    let mut raster = vec![0u8; 3 * LOCAL_ROWS * LOCAL_COLS];
    for r in 0..LOCAL_ROWS {
        raster[r * LOCAL_COLS + 44] = 1;
        raster[2 * LOCAL_ROWS * LOCAL_COLS + r * LOCAL_COLS + 70] = 1;
    }
    let dir = tempfile::tempdir().unwrap();
    let raster_file = dir.path().join("raster.bin");
    std::fs::write(&raster_file, &raster).unwrap();
    // A domain of this run's own, so that parallel runs on one host do not meet.
    let domain = 20 + (std::process::id() % 100) as u16 + if sends == "pose" { 0 } else { 100 };
    let mut node = bridge(
        &server.url(),
        domain,
        &[
            "--upload-strategy",
            "every-frame",
            "--min-publish-interval-ms",
            "0",
            "--pose-type",
            pose_type,
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .expect("start hrmap-ros2");

    let (x_m, y_m, yaw_rad) = (100.0, 50.0, 0.1);
    let out = dir.path().join("grids.json");
    let participant = Command::new(&python)
        .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/ros2/participant.py"))
        .arg(domain.to_string())
        .arg(&raster_file)
        .arg(&out)
        .args([x_m, y_m, yaw_rad].map(|v| v.to_string()))
        .arg("60")
        .arg(sends)
        // Loopback only, unicast discovery: no multicast needed on the host (RustDDS also
        // announces itself to the localhost ports of the domain's participants).
        .env("CYCLONEDDS_URI", CYCLONE_LOOPBACK)
        .output()
        .expect("run the CycloneDDS participant");
    let _ = Command::new("kill")
        .args(["-TERM", &node.id().to_string()])
        .status();
    let started = Instant::now();
    let status = loop {
        if let Some(s) = node.try_wait().unwrap() {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "hrmap-ros2 did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let node_out = node.wait_with_output().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&node_out.stdout),
        String::from_utf8_lossy(&node_out.stderr),
    );
    assert!(
        participant.status.success(),
        "the participant failed: {}\nbridge: {stderr}",
        String::from_utf8_lossy(&participant.stderr)
    );
    assert!(
        status.success(),
        "hrmap-ros2 exited with {status}: {stderr}"
    );
    assert!(stdout.contains("uploaded 1 dropped 0"), "{stdout}");

    let got: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(got["sent_image"], true);
    let pose = Pose2::new(x_m, y_m, yaw_rad).unwrap();
    let (priors, uploads) = hrmap_e2e::rust_priors(&server.url(), "ros", pose);
    assert_eq!(uploads, 1, "the server holds the bridge's upload");
    let versions = got["versions"].as_array().unwrap();
    assert!(!versions.is_empty());
    assert!(
        versions.last().unwrap().as_u64().unwrap() >= 1,
        "{versions:?}"
    );
    let (ox, oy) = pose.ego_to_map(-30.0, -15.0);
    let mut set = 0;
    for (k, class) in CHANNEL_NAMES.iter().enumerate() {
        let g = &got["grids"][*class];
        assert_eq!(g["frame_id"], "map");
        assert_eq!(
            (g["width"].as_u64(), g["height"].as_u64()),
            (Some(200), Some(100))
        );
        assert!((g["resolution"].as_f64().unwrap() - 0.3).abs() < 1e-6);
        let origin: Vec<f64> = serde_json::from_value(g["origin"].clone()).unwrap();
        assert!(
            (origin[0] - ox).abs() < 1e-9 && (origin[1] - oy).abs() < 1e-9,
            "{origin:?}"
        );
        assert!((2.0 * origin[2].atan2(origin[3]) - yaw_rad).abs() < 1e-9);
        let data: Vec<i64> = serde_json::from_value(g["data"].clone()).unwrap();
        assert_eq!(data.len(), LOCAL_ROWS * LOCAL_COLS);
        for j in 0..LOCAL_COLS {
            for i in 0..LOCAL_ROWS {
                let want =
                    100 * i64::from(priors.local.get(k, LOCAL_ROWS - 1 - i, LOCAL_COLS - 1 - j));
                assert_eq!(data[j * LOCAL_ROWS + i], want, "{class} cell ({i}, {j})");
            }
        }
        set += data.iter().filter(|&&v| v == 100).count();
    }
    assert!(
        set > 300,
        "the uploaded divider and boundary are in the grids ({set} cells)"
    );
}

#[test]
fn bad_arguments_are_refused_before_anything_starts() {
    for (args, says) in [
        (
            vec!["--upload-strategy", "sometimes"],
            "invalid value 'sometimes'",
        ),
        (vec!["--compact-every-m", "0"], "--compact-every-m"),
        (vec!["--pose-type", "twist"], "invalid value 'twist'"),
        (vec!["--refresh-timeout-ms", "0"], "--refresh-timeout-ms"),
        (vec!["--client-cert", "/nonexistent.pem"], "--client-key"),
        (vec!["--ca-cert", "/nonexistent.pem"], "/nonexistent.pem"),
        (vec!["--pose-topic", "no spaces allowed"], "topic name"),
    ] {
        // A server that is not there: each is refused before connecting, but the topic name,
        // checked after, needs one; --lazy connects on first use.
        let out = bridge("http://127.0.0.1:9", 231, &args)
            .arg("--lazy")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
    let out = bridge("http://127.0.0.1:9", 232, &[]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("connecting to http://127.0.0.1:9"),
        "{stderr}"
    );
}
