//! `bake::load_scene` on arbitrary bytes as a `.glb` / `.gltf` file.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    relight_fuzz::check_scene_bytes(data);
});
