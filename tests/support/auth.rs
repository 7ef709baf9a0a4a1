//! Helpers for the access-control tests: tokens made with `hrmap-server token create`, the
//! `hrmap` CLI run with a token, and assertions on refusals by their status name.

use std::process::{Command, Output};

use crate::bin_path;

/// `hrmap-server token ARGS --db DB`: stdout, asserting success.
pub fn token_cmd(db: &str, args: &[&str]) -> String {
    let out = Command::new(bin_path("hrmap-server"))
        .arg("token")
        .args(args)
        .args(["--db", db])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "token {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A new token: the last line of `token create`.
pub fn new_token(db: &str, args: &[&str]) -> String {
    let mut all = vec!["create"];
    all.extend_from_slice(args);
    let out = token_cmd(db, &all);
    let token = out.lines().last().unwrap().trim().to_owned();
    assert!(token.starts_with("hrmap_"), "{out}");
    token
}

/// `hrmap ARGS` with `token` in HRMAP_TOKEN (None: none).
pub fn hrmap_as(token: Option<&str>, args: &[&str]) -> Output {
    let mut cmd = Command::new(bin_path("hrmap"));
    cmd.args(args).env_remove("HRMAP_TOKEN");
    if let Some(t) = token {
        cmd.env("HRMAP_TOKEN", t);
    }
    cmd.output().unwrap()
}

/// Asserts the command succeeded, showing its stderr if not.
pub fn assert_ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Asserts the command failed with `status` (a gRPC status name) in its stderr.
pub fn assert_refused(out: &Output, status: &str, what: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains(status),
        "{what}: expected {status}, got {:?}: {err}",
        out.status
    );
}
