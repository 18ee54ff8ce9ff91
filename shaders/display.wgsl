// Exposure, tone map and sRGB encoding (prepended, after cube.wgsl, to pixels.wgsl and
// tonemap.wgsl): pass 3 writes each pixel's display value as well as its linear value, so no
// separate pass reads the image again. Same formulas as render::tonemap (the CPU twin).
//
// `display`: RGBA8 (pack4x8unorm, sRGB-encoded) per pixel, rows `frame.display_pitch` pixels
// apart (a multiple of 64, so that the buffer copies into the display texture as it is).
// Pixels no pass writes keep the opaque black the buffer is created with.

@group(0) @binding(9) var<storage, read_write> display: array<u32>;

fn tonemap_channel(x_in: f32, tm: u32) -> f32 {
    let x = max(x_in, 0.0);
    var y = x;
    if tm == 0u {
        y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14);
    } else if tm == 1u {
        y = x / (1.0 + x);
    }
    return clamp(y, 0.0, 1.0);
}

fn srgb_encode(v: f32) -> f32 {
    if v <= 0.0031308 {
        return 12.92 * v;
    }
    return 1.055 * pow(v, 1.0 / 2.4) - 0.055;
}

// The display value of linear RGB `c` (before exposure).
fn display_value(c_in: vec3<f32>) -> u32 {
    let c = c_in * frame.exposure;
    let e = vec3<f32>(
        srgb_encode(tonemap_channel(c.x, frame.tonemap)),
        srgb_encode(tonemap_channel(c.y, frame.tonemap)),
        srgb_encode(tonemap_channel(c.z, frame.tonemap)),
    );
    return pack4x8unorm(vec4<f32>(e, 1.0));
}

// Writes the display value of pixel `pixel` (y · width + x) of linear RGB `c`.
fn store_display(pixel: u32, c: vec3<f32>) {
    let y = pixel / frame.width;
    let x = pixel - y * frame.width;
    display[y * frame.display_pitch + x] = display_value(c);
}
