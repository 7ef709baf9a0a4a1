#!/bin/sh
# Creates empty stand-ins for the workspace's source files (libraries, binaries, benches,
# build scripts but proto's), so that the image's dependency layer builds every dependency
# from the manifests and Cargo.lock alone; the real sources replace them in the next layer.
set -eu
for lib in core/src/lib.rs proto/src/lib.rs server/src/lib.rs client/src/lib.rs \
    cli/src/lib.rs render/src/lib.rs gis/src/lib.rs capi/src/lib.rs ros2/src/lib.rs tests/support/lib.rs test-support/src/lib.rs; do
    mkdir -p "$(dirname "$lib")"
    [ -f "$lib" ] || : >"$lib"
done
for main in server/src/main.rs cli/src/bin/hrmap/main.rs ros2/src/main.rs build.rs; do
    mkdir -p "$(dirname "$main")"
    [ -f "$main" ] || echo 'fn main() {}' >"$main"
done
for bench in core/benches/core.rs server/benches/ingest.rs client/benches/frame.rs \
    client/benches/onnx.rs render/benches/render.rs capi/benches/local_map.rs \
    capi/benches/local_map_paired.rs; do
    mkdir -p "$(dirname "$bench")"
    [ -f "$bench" ] || echo 'fn main() {}' >"$bench"
done
