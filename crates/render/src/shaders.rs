//! WGSL sources of the passes, embedded with `include_str!`. `cube.wgsl` (the frame uniform
//! and cube-map geometry) is prepended to the passes that use it; no other preprocessing.

/// Pass 1, entry points `splat`, `normalize` and `project`.
pub const LIGHT: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/light.wgsl")
);
/// Pass 2, entry points `block_coeffs` (L_g in a uniform binding) and `block_coeffs_storage`.
pub const BLOCKS: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/blocks.wgsl")
);
/// Pass 3, entry points `surface` and `background`.
pub const PIXELS: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/pixels.wgsl")
);
/// Output pass, entry point `tonemap`.
pub const TONEMAP: &str = concat!(
    include_str!("../../../shaders/cube.wgsl"),
    include_str!("../../../shaders/tonemap.wgsl")
);
/// Bandwidth roofline, entry point `copy`.
pub const COPY: &str = include_str!("../../../shaders/copy.wgsl");

/// Every shader with its name and entry points (for validation and pipeline creation).
pub const ALL: [(&str, &str, &[&str]); 5] = [
    ("light.wgsl", LIGHT, &["splat", "normalize", "project"]),
    (
        "blocks.wgsl",
        BLOCKS,
        &["block_coeffs", "block_coeffs_storage"],
    ),
    ("pixels.wgsl", PIXELS, &["surface", "background"]),
    ("tonemap.wgsl", TONEMAP, &["tonemap"]),
    ("copy.wgsl", COPY, &["copy"]),
];
