//! libFuzzer target: `hrmap_fuzz::proto_replies` on each input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hrmap_fuzz::proto_replies(data));
