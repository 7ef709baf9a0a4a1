//! The committed header, `capi/include/hrmap.h`, is the one cbindgen generates from this
//! crate today (`HRMAP_BLESS_HEADER=1 cargo test -p hrmap-capi --test header` rewrites it).

use std::path::Path;

#[test]
fn the_committed_header_is_the_generated_one() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).unwrap();
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen reads the crate")
        .write(&mut generated);
    let generated = String::from_utf8(generated).unwrap();
    for name in [
        "hrmap_connect",
        "hrmap_client_free",
        "hrmap_local_map",
        "hrmap_upload_raster",
        "hrmap_flush",
        "hrmap_last_error",
        "HRMAP_OK",
        "HRMAP_LOCAL_MAP_LEN",
    ] {
        assert!(
            generated.contains(name),
            "{name} missing from the generated header"
        );
    }
    let path = crate_dir.join("include/hrmap.h");
    if std::env::var_os("HRMAP_BLESS_HEADER").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "{} differs from what cbindgen generates from capi/src: rerun with \
         HRMAP_BLESS_HEADER=1 and commit it",
        path.display()
    );
}
