#![no_main]
// The texel reader: see vtex::fuzz::texel.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::texel(data));
