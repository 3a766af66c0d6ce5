#![no_main]
// The manifest reader: see vtex::fuzz::manifest.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::manifest(data));
