//! `hrmap_local_map` on a cache hit against the Rust calls it wraps, on one thread, against a
//! real server in-process on loopback (its own runtime and threads): the map holds a drive of
//! 20 uploaded frames and every call asks for the priors at one pose on it, so each refresh is a
//! round trip that brings no tile (the cache is warm) and the priors are recomputed.
//! - `rust_priors`: `TileCache::refresh` then `priors_into` (what `Vehicle::step` does);
//! - `rust_priors_as_floats`: the same, then the four buffers filled as the C call fills them
//!   (what the ONNX perception does before a run);
//! - `c_local_map`: `hrmap_local_map` through the C ABI (the same work, the lock, the copy).
//!
//! Run: `cargo bench -p hrmap-capi --bench local_map` (on divan; its flags follow `--`).

#![allow(unsafe_code)] // calls the C ABI

mod common;

use std::sync::LazyLock;

use common::{Buffers, CReader, RustReader, SERVER};
use divan::Bencher;

#[divan::bench(sample_count = 200)]
fn rust_priors(b: Bencher) {
    let mut r = RustReader::new();
    b.bench_local(|| r.read());
}

#[divan::bench(sample_count = 200)]
fn rust_priors_as_floats(b: Bencher) {
    let mut r = RustReader::new();
    let mut out = Buffers::new();
    b.bench_local(|| {
        r.read();
        out.fill(&r.priors);
    });
}

#[divan::bench(sample_count = 200)]
fn c_local_map(b: Bencher) {
    let mut c = CReader::new();
    b.bench_local(|| c.read());
}

fn main() {
    LazyLock::force(&SERVER);
    divan::main();
}
