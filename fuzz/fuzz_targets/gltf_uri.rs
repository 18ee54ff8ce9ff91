//! `bake::load_scene` on arbitrary `.gltf` bytes beside files its URIs may name (a FIFO,
//! `/dev/zero`, a sparse 4 GiB file, links out of the folder).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    relight_fuzz::check_gltf_uri_bytes(data);
});
