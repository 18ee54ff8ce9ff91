// Exposure, tone map and sRGB encoding (prepended, after cube.wgsl, to pixels.wgsl and
// tonemap.wgsl): pass 3 writes each pixel's display value as well as its linear value, so no
// separate pass reads the image again. Same formulas as render::tonemap (the CPU twin).
//
// `display`: RGBA8 (pack4x8unorm, sRGB-encoded) per pixel, rows `frame.display_pitch` pixels
// apart (a multiple of 64, so that the buffer copies into the display texture as it is).
// Pixels no pass writes keep the opaque black the buffer is created with.

@group(0) @binding(9) var<storage, read_write> display: array<u32>;

fn tonemap_channel(x_in: f32, tm: u32) -> f32 {
    // Clamped as tonemap.rs's MAX_EXPOSED: extreme exposures saturate to white.
    let x = clamp(x_in, 0.0, 1e18);
    var y = x;
    if tm == 0u {
        y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14);
    } else if tm == 1u {
        y = x / (1.0 + x);
    }
    return clamp(y, 0.0, 1.0);
}

// sRGB encoding of v ∈ [0, 1] without `pow`: above the linear toe, 1.055 v^(1/2.4) − 0.055 is
// replaced by a fit in v^(1/2), v^(1/4), v^(1/8) and v (reweighted least squares; largest
// error 3.2·10⁻⁵ in f32, 0.008 of an 8-bit level, so the encoded byte differs from the exact
// one only where the exact value lies within that of a rounding boundary). Three square roots
// instead of a logarithm and an exponential, which dominate the per-pixel pass of the cheapest
// models on a CPU adapter (`cargo bench -p render`).
fn srgb_encode(v: vec3<f32>) -> vec3<f32> {
    let s1 = sqrt(v);
    let s2 = sqrt(s1);
    let s3 = sqrt(s2);
    let curve = 0.653968422 * s1 + 0.688755014 * s2 - 0.318510972 * s3 - 0.0201856529 * v
        - 0.00405823429;
    return select(curve, 12.92 * v, v <= vec3<f32>(0.0031308));
}

// The display value of linear RGB `c` (before exposure).
fn display_value(c_in: vec3<f32>) -> u32 {
    let c = c_in * frame.exposure;
    let t = vec3<f32>(
        tonemap_channel(c.x, frame.tonemap),
        tonemap_channel(c.y, frame.tonemap),
        tonemap_channel(c.z, frame.tonemap),
    );
    return pack4x8unorm(vec4<f32>(srgb_encode(t), 1.0));
}

// Writes the display value of pixel `pixel` (y · width + x) of linear RGB `c`. Where the rows
// are not padded (the width is a multiple of 64) the display index is the pixel's; otherwise
// one integer division (a scalar loop per SIMD group on a CPU adapter).
fn store_display(pixel: u32, c: vec3<f32>) {
    var at = pixel;
    if frame.display_pitch != frame.width {
        let y = pixel / frame.width;
        at = y * frame.display_pitch + (pixel - y * frame.width);
    }
    display[at] = display_value(c);
}
