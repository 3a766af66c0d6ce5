#![no_main]
// The shared cache entry decoder: see vtex::fuzz::cache_entry.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::cache_entry(data));
