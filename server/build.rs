//! Sets `cfg(hrmap_postgres_tests)` when `HRMAP_TEST_POSTGRES_URL` is set at build time: the
//! PostgreSQL variants of the storage tests run then, and are reported ignored otherwise.

fn main() {
    println!("cargo:rustc-check-cfg=cfg(hrmap_postgres_tests)");
    println!("cargo:rerun-if-env-changed=HRMAP_TEST_POSTGRES_URL");
    if std::env::var_os("HRMAP_TEST_POSTGRES_URL").is_some_and(|v| !v.is_empty()) {
        println!("cargo:rustc-cfg=hrmap_postgres_tests");
    }
}
