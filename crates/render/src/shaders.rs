//! WGSL sources of the passes, embedded with `include_str!`. `cube.wgsl` (the frame uniform
//! and cube-map geometry) is prepended to the passes that use it, `display.wgsl` (tone map and
//! sRGB) to pass 3 and the output pass, one of `light_atomic_*.wgsl` to pass 1; no other
//! preprocessing.

/// Pass 1, entry points `splat`, `normalize` and `project`, accumulating by compare-exchange
/// loops on `u32` atomics (any adapter).
pub const LIGHT: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/light_atomic_cas.wgsl"),
    include_str!("../../../shaders/light.wgsl")
);
/// [`LIGHT`] with `f32` atomics, for devices with `wgpu::Features::SHADER_FLOAT32_ATOMIC`
/// (naga capability `SHADER_FLOAT32_ATOMIC`).
pub const LIGHT_F32_ATOMIC: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/light_atomic_f32.wgsl"),
    include_str!("../../../shaders/light.wgsl")
);
/// Pass 2, entry points `block_coeffs` (L_g in a uniform binding) and `block_coeffs_storage`.
pub const BLOCKS: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/blocks.wgsl")
);
/// Pass 3, entry points `surface` and `background` (linear and display values).
pub const PIXELS: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/display.wgsl"),
    include_str!("../../../shaders/pixels.wgsl")
);
/// Output pass, entry point `tonemap`: display values from the linear image.
pub const TONEMAP: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/display.wgsl"),
    include_str!("../../../shaders/tonemap.wgsl")
);
/// Bandwidth roofline, entry point `copy`.
pub const COPY: &str = include_str!("../../../shaders/copy.wgsl");

/// Every shader with its name and entry points (for validation and pipeline creation).
pub const ALL: [(&str, &str, &[&str]); 5] = [
    (
        "light.wgsl",
        LIGHT,
        &["splat", "normalize", "project", "project_serial"],
    ),
    (
        "blocks.wgsl",
        BLOCKS,
        &["block_coeffs", "block_coeffs_storage"],
    ),
    ("pixels.wgsl", PIXELS, &["surface", "background"]),
    ("tonemap.wgsl", TONEMAP, &["tonemap"]),
    ("copy.wgsl", COPY, &["copy"]),
];
