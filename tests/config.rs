//! `hrmap-server`'s settings from their three sources: a flag, its `HRMAP_*` environment
//! variable and the key of the same name in a `--config` TOML file (flag > environment > file >
//! default), what `hrmap-server config` prints (secrets redacted), and the refusals at start.

use std::path::Path;
use std::process::{Command, Output};

use hrmap_e2e::{bin_path, hrmap, hrmap_ok, ServerProcess};

/// `hrmap-server ARGS` with the variables `env` (and no other `HRMAP_*` setting).
fn server(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(bin_path("hrmap-server"));
    for (k, _) in std::env::vars() {
        if k.starts_with("HRMAP_") {
            cmd.env_remove(k);
        }
    }
    cmd.args(args).envs(env.iter().copied()).output().unwrap()
}

/// The value of `key` in what `hrmap-server config ARGS` printed.
fn effective(args: &[&str], env: &[(&str, &str)], key: &str) -> String {
    let out = server(&[&["config"], args].concat(), env);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "config {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(!lines.is_empty());
    lines
        .iter()
        .find_map(|l| l.strip_prefix(&format!("{key} = ")))
        .unwrap_or_else(|| panic!("no {key} in {stdout}"))
        .to_owned()
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

#[test]
fn each_source_sets_a_setting_and_a_flag_beats_its_variable_beats_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "server.toml",
        "max-batch = 64\ndrain-timeout-s = 3\ncompact-upload-log = true\nauth = \"tokens\"\n",
    );
    let f = ["--config", file.as_str()];
    // Defaults.
    assert_eq!(effective(&[], &[], "max-batch"), "512");
    assert_eq!(effective(&[], &[], "compact-upload-log"), "false");
    // Each source alone.
    assert_eq!(effective(&["--max-batch", "8"], &[], "max-batch"), "8");
    assert_eq!(
        effective(&[], &[("HRMAP_MAX_BATCH", "16")], "max-batch"),
        "16"
    );
    assert_eq!(effective(&f, &[], "max-batch"), "64");
    assert_eq!(effective(&f, &[], "drain-timeout-s"), "3.0");
    assert_eq!(effective(&f, &[], "compact-upload-log"), "true");
    assert_eq!(effective(&f, &[], "auth"), "\"tokens\"");
    assert_eq!(
        effective(&[], &[("HRMAP_CONFIG", file.as_str())], "max-batch"),
        "64"
    );
    // Precedence: flag > environment > file.
    let env = [("HRMAP_MAX_BATCH", "16")];
    assert_eq!(effective(&f, &env, "max-batch"), "16");
    assert_eq!(
        effective(&[&f[..], &["--max-batch", "8"]].concat(), &env, "max-batch"),
        "8"
    );
    assert_eq!(
        effective(&[&f[..], &["--max-batch=8"]].concat(), &[], "max-batch"),
        "8"
    );
    // The file's other keys still apply under a flag for one of them.
    assert_eq!(
        effective(
            &[&f[..], &["--max-batch", "8"]].concat(),
            &env,
            "drain-timeout-s"
        ),
        "3.0"
    );
    assert_eq!(
        effective(
            &[],
            &[("HRMAP_COMPACT_UPLOAD_LOG", "true")],
            "compact-upload-log"
        ),
        "true"
    );
}

#[test]
fn a_served_setting_takes_effect_from_each_source() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "one.toml", "max-maps = 1\n");
    let file_with_flag = write(dir.path(), "two.toml", "max-maps = 1\n");
    for (n, (extra, env, maps)) in [
        (vec!["--max-maps", "1"], vec![], 1),
        (vec![], vec![("HRMAP_MAX_MAPS", "1")], 1),
        (vec!["--config", file.as_str()], vec![], 1),
        // The flag over the file.
        (
            vec!["--config", file_with_flag.as_str(), "--max-maps", "2"],
            vec![],
            2,
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let db = format!("sqlite://{}", dir.path().join(format!("{n}.db")).display());
        let args = [
            &[
                "serve",
                "--db",
                &db,
                "--grpc",
                "127.0.0.1:0",
                "--http",
                "127.0.0.1:0",
            ][..],
            &extra,
        ]
        .concat();
        let s = ServerProcess::start_args_env(&args, &env);
        for m in 0..maps {
            hrmap_ok(&[
                "map",
                "create",
                "--server",
                &s.url(),
                "--name",
                &format!("m{m}"),
            ]);
        }
        let over = hrmap(&["map", "create", "--server", &s.url(), "--name", "over"]);
        assert!(!over.status.success(), "{extra:?} {env:?}");
        assert!(
            String::from_utf8_lossy(&over.stderr).contains("RESOURCE_EXHAUSTED")
                || String::from_utf8_lossy(&over.stderr).contains("maps"),
            "{}",
            String::from_utf8_lossy(&over.stderr)
        );
    }
}

#[test]
fn bad_settings_are_refused_at_start_naming_the_key_or_file_and_create_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("never.db");
    let db = format!("sqlite://{}", db_path.display());
    let unknown = write(dir.path(), "unknown.toml", "max-bach = 3\n");
    let bad_value = write(dir.path(), "bad.toml", "max-batch = \"many\"\n");
    let bad_type = write(dir.path(), "table.toml", "[max-batch]\nx = 1\n");
    let not_toml = write(dir.path(), "garbage.toml", "max-batch = = 3\n");
    let bad_check = write(dir.path(), "check.toml", "handshake-timeout-s = 0\n");
    let missing = dir.path().join("missing.toml");
    let missing = missing.to_str().unwrap();
    // (arguments, environment, what the refusal names)
    type Case<'a> = (Vec<&'a str>, Vec<(&'a str, &'a str)>, Vec<&'a str>);
    let cases: Vec<Case> = vec![
        (vec!["--config", missing], vec![], vec!["missing.toml"]),
        (
            vec!["--config", &unknown],
            vec![],
            vec!["unknown.toml", "`max-bach`"],
        ),
        (
            vec!["--config", &bad_value],
            vec![],
            vec!["bad.toml", "`max-batch`", "many"],
        ),
        (
            vec!["--config", &bad_type],
            vec![],
            vec!["table.toml", "`max-batch`"],
        ),
        (
            vec!["--config", &not_toml],
            vec![],
            vec!["garbage.toml", "not TOML"],
        ),
        (
            vec!["--config", &bad_check],
            vec![],
            vec!["--handshake-timeout-s must be a positive number"],
        ),
        (vec!["--max-batch", "x"], vec![], vec!["--max-batch"]),
        (
            vec!["--compact-rate", "-5"],
            vec![],
            vec!["--compact-rate must be 0"],
        ),
        (
            vec![],
            vec![("HRMAP_COMPACT_RATE", "inf")],
            vec!["--compact-rate must be 0"],
        ),
        (
            vec![],
            vec![("HRMAP_MAX_BATCH", "x")],
            vec!["--max-batch", "'x'"],
        ),
        (vec!["--max-bach", "3"], vec![], vec!["--max-bach"]),
        (
            vec![
                "--heartbeat-ms",
                "5000",
                "--node-id",
                "a",
                "--advertise",
                "h:1",
            ],
            vec![],
            vec!["--heartbeat-ms"],
        ),
    ];
    assert!(!cases.is_empty());
    for (args, env, expect) in cases {
        let out = server(&[&["serve", "--db", &db][..], &args].concat(), &env);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} {env:?} started");
        for e in &expect {
            assert!(
                stderr.contains(e),
                "{args:?} {env:?}: expected {e:?} in {stderr}"
            );
        }
        assert!(!db_path.exists(), "{args:?}: the database was created");
        // `config` refuses the same.
        let out = server(&[&["config", "--db", &db][..], &args].concat(), &env);
        assert!(!out.status.success(), "config {args:?} {env:?}");
    }
}

#[test]
fn config_prints_the_effective_settings_with_the_password_redacted() {
    let dir = tempfile::tempdir().unwrap();
    let url = "postgres://hrmap:s3cret-pw@db.example:5432/hrmap";
    let file = write(dir.path(), "db.toml", &format!("db = \"{url}\"\n"));
    for (args, env) in [
        (vec!["--db", url], vec![]),
        (vec![], vec![("HRMAP_DB", url)]),
        (vec!["--config", file.as_str()], vec![]),
    ] {
        let out = server(&[&["config"][..], &args].concat(), &env);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(!stdout.contains("s3cret"), "{stdout}");
        assert!(
            stdout.contains("db = \"postgres://hrmap:***@db.example:5432/hrmap\""),
            "{stdout}"
        );
        // What it prints is a configuration file the server takes back.
        let printed = write(dir.path(), "printed.toml", &stdout.replace("***", "x"));
        let again = server(&["config", "--config", &printed], &[]);
        assert!(
            again.status.success(),
            "{}",
            String::from_utf8_lossy(&again.stderr)
        );
        assert_eq!(
            String::from_utf8_lossy(&again.stdout),
            stdout,
            "the printed file reads back"
        );
    }
}

#[test]
fn config_prints_the_tile_bound_an_unset_tile_memory_mb_takes_here() {
    let out = server(&["config"], &[]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let derived: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("# tile-memory-mb is unset: "))
        .and_then(|rest| rest.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no derived tile bound in {stdout}"));
    assert!(derived >= 64, "{derived}");
    let set = effective(&["--tile-memory-mb", "100"], &[], "tile-memory-mb");
    assert_eq!(set, "100");
    // The server-wide compact budget likewise: 2,000,000 units a second per core.
    let rate: f64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("# compact-rate is unset: "))
        .and_then(|rest| rest.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no derived compact rate in {stdout}"));
    let cores = std::thread::available_parallelism().unwrap().get() as f64;
    assert_eq!(rate, 2e6 * cores);
    let out = server(
        &["config", "--tile-memory-mb", "100", "--compact-rate", "0"],
        &[],
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("is unset"));
}
