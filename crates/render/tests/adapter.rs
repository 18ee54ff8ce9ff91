//! Adapter selection honours `WGPU_ADAPTER_NAME` and reports a missing adapter as an error.
//! (Its own test binary: it changes the process environment.)

use render::{Gpu, RenderError};

#[test]
fn adapter_name_filter_is_honoured() {
    if render::gpu_tests_disabled() {
        eprintln!("RELIGHT_NO_GPU set: skipping GPU test");
        return;
    }
    // SAFETY: this binary has a single test, so no other thread reads the environment.
    unsafe { std::env::set_var("WGPU_ADAPTER_NAME", "no-such-adapter-anywhere") };
    match Gpu::new_headless() {
        Err(RenderError::NoAdapter(why)) => assert!(why.contains("WGPU_ADAPTER_NAME"), "{why}"),
        Err(e) => panic!("unexpected error: {e}"),
        Ok(g) => panic!("the filter was ignored: got {}", g.adapter_info.name),
    }
    // SAFETY: as above.
    unsafe { std::env::remove_var("WGPU_ADAPTER_NAME") };
    let gpu = Gpu::new_headless().expect("an adapter (install lavapipe or set RELIGHT_NO_GPU=1)");
    let name = gpu.adapter_info.name.clone();
    // The software adapter comes first when there is one.
    if gpu.adapter_info.device_type != wgpu::DeviceType::Cpu {
        eprintln!("no software adapter; got {name}");
    }
    let part: String = name.chars().take(4).collect();
    // SAFETY: as above.
    unsafe { std::env::set_var("WGPU_ADAPTER_NAME", part.to_uppercase()) };
    let again = Gpu::new_headless().expect("the same adapter by name");
    assert!(
        again
            .adapter_info
            .name
            .to_lowercase()
            .contains(&part.to_lowercase())
    );
}
