//! Compiles `proto/hrmap/v1/hrmap.proto` with protox (no system protoc) and writes the file
//! descriptor set used by gRPC reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "proto/hrmap/v1/hrmap.proto";
    println!("cargo:rerun-if-changed={proto}");
    let fds = protox::compile([proto], ["proto"])?;
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("hrmap_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        // Byte fields are `Bytes`: tiles and rasters are shared, not copied.
        .bytes(".")
        // No transport-specific constructors: the crate builds without tonic's transport.
        .build_transport(false)
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
