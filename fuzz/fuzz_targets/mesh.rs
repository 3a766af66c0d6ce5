#![no_main]
// The mesh reader: see vtex::fuzz::mesh.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::mesh(data));
