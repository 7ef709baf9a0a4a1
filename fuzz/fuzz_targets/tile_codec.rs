//! libFuzzer target: `hrmap_fuzz::tile_codec` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_fuzz::tile_codec(data));
