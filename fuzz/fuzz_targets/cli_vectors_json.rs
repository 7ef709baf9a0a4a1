//! libFuzzer target: `hrmap_cli::fuzzing::vectors_json` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_cli::fuzzing::vectors_json(data));
