#![no_main]
// The patches reader: see vtex::fuzz::patches.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::patches(data));
