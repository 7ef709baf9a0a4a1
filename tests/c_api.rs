//! The C ABI (`capi/`, `libhrmap_c`) from C against a real server: `capi/tests/c/hrmap_test.c`
//! compiled by the system C compiler against the committed header and the built library, run
//! against `hrmap-server` on loopback (every error path, uploads, flush, 8 threads on one
//! client), its priors compared value for value with the Rust client's at the same pose; the
//! same program under valgrind and under AddressSanitizer, with no invalid access and no leak;
//! the C++ example built by CMake; a client certificate against `--auth mtls`.

use std::path::{Path, PathBuf};
use std::process::Command;

use hrmap_core::{Pose2, Priors};
use hrmap_e2e::auth::{assert_ok, hrmap_as};
use hrmap_e2e::{bin_path, ServerProcess, TestDb};

mod pki;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Compiles `capi/tests/c/{name}.c` into `dir/name` against `capi/include/hrmap.h` and the
/// workspace's `libhrmap_c.so`, with `cflags` added.
fn compile_c(dir: &Path, name: &str, cflags: &[&str]) -> PathBuf {
    let lib = bin_path("libhrmap_c.so");
    let lib_dir = lib.parent().unwrap();
    let exe = dir.join(name);
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-g"])
        .args(cflags)
        .arg("-o")
        .arg(&exe)
        .arg(repo().join(format!("capi/tests/c/{name}.c")))
        .arg("-I")
        .arg(repo().join("capi/include"))
        .arg("-L")
        .arg(lib_dir)
        .arg(format!("-Wl,-rpath,{}", lib_dir.display()))
        .args(["-lhrmap_c", "-lpthread"])
        .output()
        .expect("the system C compiler (cc) runs");
    assert!(
        out.status.success(),
        "cc failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

async fn connect(url: &str) -> hrmap_client::MapConnection {
    hrmap_client::MapConnection::builder(url)
        .connect()
        .await
        .unwrap()
}

fn create_maps(url: &str, names: &[&str]) {
    let rt = hrmap_e2e::runtime();
    rt.block_on(async {
        let mut conn = connect(url).await;
        for name in names {
            conn.admin()
                .create_map_default(name, hrmap_core::PolicyKind::Paper)
                .await
                .unwrap();
        }
    });
}

/// The Rust client's priors at `pose`.
fn rust_priors(url: &str, map: &str, pose: Pose2) -> Priors {
    hrmap_e2e::rust_priors(url, map, pose).0
}

fn read_as<T: Copy, const N: usize>(path: &Path, from: impl Fn([u8; N]) -> T) -> Vec<T> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(bytes.len() % N, 0, "{}", path.display());
    bytes
        .chunks_exact(N)
        .map(|c| from(c.try_into().unwrap()))
        .collect()
}

#[test]
fn the_c_abi_reads_the_priors_the_rust_client_reads_and_reports_every_error() {
    let dir = tempfile::tempdir().unwrap();
    let server = run_c_test(dir.path(), &[], &[]);

    let priors = rust_priors(
        &server.url(),
        "c-map",
        Pose2::new(100.0, 50.5, 0.1).unwrap(),
    );
    let local = read_as(&dir.path().join("local_map.f32"), f32::from_le_bytes);
    let pos = read_as(&dir.path().join("prior_pos.i64"), i64::from_le_bytes);
    let label = read_as(&dir.path().join("prior_label.f32"), f32::from_le_bytes);
    let mask = read_as(&dir.path().join("prior_mask.u8"), |[b]: [u8; 1]| b);
    let want_local: Vec<f32> = priors
        .local
        .as_slice()
        .iter()
        .map(|&v| f32::from(v))
        .collect();
    assert!(want_local.contains(&1.0), "the drive is in the map");
    assert_eq!(local, want_local);
    assert_eq!(pos, priors.query.cells());
    let want_label: Vec<f32> = priors
        .query
        .labels()
        .iter()
        .map(|&v| f32::from(v))
        .collect();
    assert_eq!(label, want_label);
    let want_mask: Vec<u8> = priors.query.mask().iter().map(|&m| u8::from(m)).collect();
    assert!(want_mask.contains(&1));
    assert_eq!(mask, want_mask);
}

#[test]
fn the_c_abi_under_valgrind_has_no_invalid_access_and_no_leak() {
    let valgrind = Command::new("valgrind").arg("--version").output();
    assert!(
        valgrind.is_ok_and(|o| o.status.success()),
        "valgrind is missing (Debian's valgrind package): this test needs it"
    );
    let dir = tempfile::tempdir().unwrap();
    run_c_test(
        dir.path(),
        &[
            "valgrind",
            "--quiet",
            "--error-exitcode=3",
            "--leak-check=full",
            "--errors-for-leak-kinds=definite",
            "--show-leak-kinds=definite",
        ],
        &[],
    );
}

#[test]
fn the_c_abi_under_address_sanitizer_has_no_invalid_access_and_no_leak() {
    // gcc's AddressSanitizer and LeakSanitizer (libasan, with Debian's gcc) on the C side; the
    // library's own memory is checked by valgrind above.
    let dir = tempfile::tempdir().unwrap();
    run_c_test(
        dir.path(),
        &[
            "env",
            "ASAN_OPTIONS=detect_leaks=1:abort_on_error=0:exitcode=3",
        ],
        &["-fsanitize=address", "-fno-omit-frame-pointer"],
    );
}

/// Starts a server with the C test's three maps, compiles `hrmap_test.c` (with `cflags`) and
/// runs it (after `wrapper`, a command and its arguments, when given) with its priors written
/// to `dir`; asserts it succeeded and returns the server.
fn run_c_test(dir: &Path, wrapper: &[&str], cflags: &[&str]) -> ServerProcess {
    let server = ServerProcess::start(&dir.join("c.db"), &[]);
    create_maps(&server.url(), &["c-map", "c-threads", "c-compact"]);
    let exe = compile_c(dir, "hrmap_test", cflags);
    let mut cmd = match wrapper.split_first() {
        Some((tool, args)) => {
            let mut c = Command::new(tool);
            c.args(args).arg(&exe);
            c
        }
        None => Command::new(&exe),
    };
    let out = cmd
        .args([&server.url(), "c-map", "c-threads"])
        .arg(dir)
        .arg("c-compact")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the C test {wrapper:?} failed ({}):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    server
}

/// FNV-1a 64 of each of the priors' buffers as the C++ example hashes them (local_map,
/// prior_pos, prior_label, prior_mask; floats and integers little-endian).
fn priors_fnv(p: &Priors) -> String {
    let fnv = |bytes: &[u8]| {
        bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        })
    };
    let local: Vec<u8> = p
        .local
        .as_slice()
        .iter()
        .flat_map(|&v| f32::from(v).to_le_bytes())
        .collect();
    let pos: Vec<u8> = p
        .query
        .cells()
        .iter()
        .flat_map(|c| c.to_le_bytes())
        .collect();
    let label: Vec<u8> = p
        .query
        .labels()
        .iter()
        .flat_map(|&l| f32::from(l).to_le_bytes())
        .collect();
    let mask: Vec<u8> = p.query.mask().iter().map(|&m| u8::from(m)).collect();
    [local, pos, label, mask]
        .iter()
        .map(|b| format!("{:016x}", fnv(b)))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn the_cpp_example_builds_with_cmake_against_the_installed_library_and_reads_the_rust_priors() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = dir.path().join("prefix");
    let lib_dir = bin_path("libhrmap_c.so").parent().unwrap().to_path_buf();
    let run = |cmd: &mut Command, what: &str| {
        let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
        assert!(
            out.status.success(),
            "{what}:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    run(
        Command::new(repo().join("scripts/install-capi"))
            .arg(&prefix)
            .arg(&lib_dir),
        "scripts/install-capi",
    );
    let pc = run(
        Command::new("pkg-config")
            .args(["--libs", "--cflags", "hrmap"])
            .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig")),
        "pkg-config hrmap (Debian's pkg-config: scripts/cxx-env)",
    );
    assert!(pc.contains("-lhrmap_c"), "{pc}");
    let build = dir.path().join("build");
    run(
        Command::new("cmake")
            .arg("-S")
            .arg(repo().join("capi/examples/cpp"))
            .arg("-B")
            .arg(&build)
            .arg(format!("-DCMAKE_PREFIX_PATH={}", prefix.display())),
        "cmake configure (Debian's cmake: scripts/cxx-env)",
    );
    run(
        Command::new("cmake").arg("--build").arg(&build),
        "cmake --build",
    );

    let server = ServerProcess::start(&dir.path().join("cpp.db"), &[]);
    create_maps(&server.url(), &["cpp-map"]);
    let printed = run(
        Command::new(build.join("hrmap_example")).args([&server.url(), "cpp-map"]),
        "the C++ example",
    );
    let priors = rust_priors(
        &server.url(),
        "cpp-map",
        Pose2::new(215.0, 80.0, 0.05).unwrap(),
    );
    let kept = priors.query.mask().iter().filter(|&&m| m).count();
    assert!(kept > 0, "the drive is in the priors");
    let ones: usize = priors
        .local
        .as_slice()
        .iter()
        .map(|&v| usize::from(v))
        .sum();
    let want = format!("kept {kept} ones {ones} fnv {}\n", priors_fnv(&priors));
    assert_eq!(printed, want);
}

#[test]
fn the_c_abi_presents_a_vehicle_certificate_to_a_server_with_mtls() {
    let pki = pki::Pki::new();
    let d = pki.path();
    let admin = pki::write_pair(d, "admin", pki.ca.issue("ops", Some("admin"), false));
    let car = pki::write_pair(d, "car1", pki.ca.issue("car-1", None, false));
    let db = TestDb::sqlite("c-mtls");
    let server = pki.mtls_server(db.url());
    let https = format!("https://{}", server.grpc);
    let created = hrmap_as(
        None,
        &[
            "map",
            "create",
            "--name",
            "c-mtls",
            "--policy",
            "paper",
            "--server",
            &https,
            "--ca-cert",
            &pki.ca_pem,
            "--client-cert",
            &admin.0,
            "--client-key",
            &admin.1,
        ],
    );
    assert_ok(&created, "the admin creates the map");
    let exe = compile_c(d, "hrmap_mtls", &[]);
    let out = Command::new(&exe)
        .args([&https, "c-mtls", &pki.ca_pem, &car.0, &car.1])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the C mTLS test failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
