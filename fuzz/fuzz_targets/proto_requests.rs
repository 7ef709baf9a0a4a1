//! libFuzzer target: `hrmap_fuzz::proto_requests` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_fuzz::proto_requests(data));
