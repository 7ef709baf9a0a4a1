//! libFuzzer target: `hrmap_fuzz::compact_update` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_fuzz::compact_update(data));
