//! The README's five-minute tour, run as written: every `sh` block of its "A five-minute tour"
//! section becomes one bash script (`set -euo pipefail`, so any failing command or `grep` that
//! finds nothing fails the test) run from the repository's root against the server the tour
//! itself starts. Four things differ from a newcomer's paste, each so that the test can run
//! beside others: the binaries are this build's (the tour's `cargo build` and `export PATH`
//! lines are skipped and this build's folder is put first on `PATH`), the server listens on
//! free ports (`HRMAP_GRPC`/`HRMAP_HTTP` for the server, `HRMAP_SERVER` for the tools, and
//! `127.0.0.1:8080` in the tour's URLs replaced by the chosen HTTP address), no other `HRMAP_*`
//! variable is inherited, and the script ends with the tour's last step, `kill %1`.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use hrmap_e2e::{bin_path, free_port};

/// The `sh` blocks of the README section headed `heading`, in order.
fn sh_blocks(readme: &str, heading: &str) -> Vec<String> {
    let start = readme
        .lines()
        .position(|l| l == heading)
        .unwrap_or_else(|| panic!("no {heading:?} in README.md"));
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in readme.lines().skip(start + 1) {
        if current.is_none() && line.starts_with("## ") {
            break;
        }
        match (&mut current, line) {
            (None, "```sh") => current = Some(String::new()),
            (Some(_), "```") => blocks.push(current.take().expect("a block")),
            (Some(block), l) => {
                block.push_str(l);
                block.push('\n');
            }
            (None, _) => {}
        }
    }
    assert!(current.is_none(), "an unclosed block in {heading:?}");
    blocks
}

#[test]
fn the_readme_tour_runs_as_written() {
    hrmap_e2e::require_onnx_runtime();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let blocks = sh_blocks(&readme, "## A five-minute tour");
    assert!(blocks.len() >= 4, "{blocks:?}");
    let (grpc, http) = (free_port(), free_port());
    let mut script = String::from("set -euo pipefail\n");
    let mut skipped = 0;
    for line in blocks.iter().flat_map(|b| b.lines()) {
        if line.starts_with("cargo build ") || line.starts_with("export PATH=") {
            skipped += 1;
            continue;
        }
        script.push_str(&line.replace("127.0.0.1:8080", &format!("127.0.0.1:{http}")));
        script.push('\n');
    }
    assert_eq!(skipped, 2, "the tour builds and puts its binaries on PATH");
    for step in [
        "hrmap-server serve",
        "hrmap map create",
        "hrmap replay",
        "hrmap local-map",
        "hrmap infer",
    ] {
        assert!(script.contains(step), "the tour has no {step}");
    }
    script.push_str("kill %1\nwait\n");
    let bin_dir = bin_path("hrmap");
    let bin_dir = bin_dir.parent().unwrap();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut cmd = Command::new("timeout");
    cmd.args(["600", "bash", "-c", &script])
        .current_dir(root)
        .env("PATH", path);
    for (k, _) in std::env::vars() {
        if k.starts_with("HRMAP_") {
            cmd.env_remove(k);
        }
    }
    if let Ok(cache) = std::env::var("HRMAP_CACHE") {
        // scripts/ort-lib's cache (the suite's environments), not a setting.
        cmd.env("HRMAP_CACHE", cache);
    }
    let started = std::time::Instant::now();
    let out = cmd
        .env("HRMAP_GRPC", format!("127.0.0.1:{grpc}"))
        .env("HRMAP_HTTP", format!("127.0.0.1:{http}"))
        .env("HRMAP_SERVER", format!("http://127.0.0.1:{grpc}"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the tour failed ({}):\n{script}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status
    );
    assert!(started.elapsed() < Duration::from_secs(600));
    // What the tour shows a newcomer.
    assert!(
        stdout.contains("created map 'pittsburgh' with policy evidence"),
        "{stdout}"
    );
    assert!(
        stdout.contains("\"upload_strategy\": \"compact\""),
        "{stdout}"
    );
    assert!(
        stdout.contains("wrote") && stdout.contains("local maps"),
        "{stdout}"
    );
}
