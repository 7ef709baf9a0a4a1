//! libFuzzer target: `hrmap_cli::fuzzing::av2_scenario` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(init: hrmap_cli::fuzzing::abort_on_unguarded_panics(), |data: &[u8]| hrmap_cli::fuzzing::av2_scenario(data));
