//! `hrmap_local_map` against the bare Rust call (`TileCache::refresh` + `priors_into`), paired:
//! the two calls alternate, call by call, on one thread against the same in-process server, so
//! both see the same machine (this 2-core machine's speed drifts by more than the margin
//! between runs a minute apart, which the sequential `local_map` benchmark cannot separate).
//! Each of 5 blocks makes 400 pairs, the order within a pair alternating; it prints each
//! call's median and the median of the per-pair ratios C / Rust, and the copy alone (the C
//! call's `write_priors` into the caller's buffers).
//!
//! Run: `cargo bench -p hrmap-capi --bench local_map_paired`.

#![allow(unsafe_code)] // calls the C ABI

mod common;

use std::time::{Duration, Instant};

use common::{Buffers, CReader, RustReader};

const BLOCKS: usize = 5;
const PAIRS: usize = 400;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn main() {
    let mut rust = RustReader::new();
    let mut c = CReader::new();
    let mut copy_out = Buffers::new();
    println!("| block | Rust µs (median) | C µs (median) | C / Rust (median of pairs) | copy µs |");
    println!("|---|---|---|---|---|");
    let mut all = Vec::new();
    for block in 1..=BLOCKS {
        let (mut r_us, mut c_us, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..PAIRS {
            let time_rust = |rust: &mut RustReader| {
                let t = Instant::now();
                rust.read();
                micros(t.elapsed())
            };
            let time_c = |c: &mut CReader| {
                let t = Instant::now();
                assert_eq!(c.read(), 0);
                micros(t.elapsed())
            };
            let (r, cc) = if i % 2 == 0 {
                let r = time_rust(&mut rust);
                (r, time_c(&mut c))
            } else {
                let cc = time_c(&mut c);
                (time_rust(&mut rust), cc)
            };
            r_us.push(r);
            c_us.push(cc);
            ratio.push(cc / r);
        }
        let mut copy: Vec<f64> = (0..PAIRS)
            .map(|_| {
                let t = Instant::now();
                copy_out.fill(std::hint::black_box(&rust.priors));
                micros(t.elapsed())
            })
            .collect();
        let m = median(&mut ratio);
        all.push(m);
        println!(
            "| {block} | {:.1} | {:.1} | {:+.1} % | {:.1} |",
            median(&mut r_us),
            median(&mut c_us),
            (m - 1.0) * 100.0,
            median(&mut copy)
        );
    }
    let worst = all.iter().copied().fold(f64::MIN, f64::max);
    println!(
        "worst block: C {:+.1} % against the Rust call",
        (worst - 1.0) * 100.0
    );
}
