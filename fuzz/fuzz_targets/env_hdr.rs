//! `render::env::decode_env_image` on arbitrary bytes as a Radiance `.hdr` file.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    relight_fuzz::check_env_bytes(data, "fuzz.hdr");
});
