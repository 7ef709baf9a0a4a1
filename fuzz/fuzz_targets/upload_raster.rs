//! libFuzzer target: `hrmap_fuzz::upload_raster` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_fuzz::upload_raster(data));
