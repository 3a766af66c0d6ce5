#![no_main]
// The leaves reader: see vtex::fuzz::leaves.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::leaves(data));
