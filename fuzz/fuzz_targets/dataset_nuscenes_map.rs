//! libFuzzer target: `hrmap_cli::fuzzing::nuscenes_map` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(init: hrmap_cli::fuzzing::abort_on_unguarded_panics(), |data: &[u8]| hrmap_cli::fuzzing::nuscenes_map(data));
