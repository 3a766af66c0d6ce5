#![no_main]
// Texture and EXR band decoding: see vtex::fuzz::image.
libfuzzer_sys::fuzz_target!(|data: &[u8]| vtex::fuzz::image(data));
