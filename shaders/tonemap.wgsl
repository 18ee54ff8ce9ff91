// Output pass (prepended with cube.wgsl): exposure, tone map and sRGB encoding of the linear
// image into the RGBA8 output texture. Same formulas as render::tonemap (the CPU twin).

@group(0) @binding(1) var<storage, read> linear: array<vec4<f32>>;
@group(0) @binding(2) var out_tex: texture_storage_2d<rgba8unorm, write>;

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

@compute @workgroup_size(8, 8)
fn tonemap(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= frame.width || gid.y >= frame.height {
        return;
    }
    let c = linear[gid.y * frame.width + gid.x].xyz * frame.exposure;
    let e = vec3<f32>(
        srgb_encode(tonemap_channel(c.x, frame.tonemap)),
        srgb_encode(tonemap_channel(c.y, frame.tonemap)),
        srgb_encode(tonemap_channel(c.z, frame.tonemap)),
    );
    textureStore(out_tex, vec2<i32>(i32(gid.x), i32(gid.y)), vec4<f32>(e, 1.0));
}
