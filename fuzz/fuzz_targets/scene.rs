#![no_main]
// The scene reader: see vtex::fuzz::scene.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::scene(data));
