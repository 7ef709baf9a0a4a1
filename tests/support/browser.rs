//! Headless Chromium for the viewer's tests: `tests/browser/viewer.mjs` run by Node.js with
//! playwright-core from `scripts/browser-env` (whose folder `HRMAP_BROWSER_ENV` names;
//! `scripts/test` sets it). One command per line in, one JSON answer per line out.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

/// A running browser session.
pub struct Browser {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Browser {
    /// Starts Chromium. Fails the calling test when the environment is not set up: a browser
    /// test never passes without a browser.
    pub fn start() -> Self {
        let env = std::env::var("HRMAP_BROWSER_ENV").unwrap_or_else(|_| {
            panic!(
                "HRMAP_BROWSER_ENV is not set: run the tests with scripts/test, or set it to \
                 the folder scripts/browser-env prints (it installs Chromium and playwright-core)"
            )
        });
        assert!(
            Path::new(&env)
                .join("node_modules/playwright-core")
                .is_dir(),
            "HRMAP_BROWSER_ENV={env} has no node_modules/playwright-core: run scripts/browser-env"
        );
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/viewer.mjs");
        let mut child = Command::new("node")
            .arg(script)
            .env("HRMAP_BROWSER_ENV", &env)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn node (Node.js runs the browser driver)");
        let stdin = child.stdin.take().expect("stdin");
        let stdout = BufReader::new(child.stdout.take().expect("stdout"));
        Self {
            child,
            stdin,
            stdout,
        }
    }

    /// Sends one command; its answer (a JSON object with `ok`).
    pub fn send(&mut self, command: &str) -> serde_json::Value {
        writeln!(self.stdin, "{command}").expect("write to the browser driver");
        self.stdin.flush().unwrap();
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .expect("read from the browser driver");
        assert!(
            !line.is_empty(),
            "the browser driver exited before answering '{command}'"
        );
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("answer '{line}': {e}"))
    }

    /// Sends one command and asserts it succeeded; its answer.
    pub fn ok(&mut self, command: &str) -> serde_json::Value {
        let answer = self.send(command);
        assert_eq!(answer["ok"], true, "'{command}': {answer}");
        answer
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let _ = self.stdin.flush();
        // Give Chromium a moment to close, then make sure it is gone.
        for _ in 0..50 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
