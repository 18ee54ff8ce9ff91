// Pass 3 (prepended with cube.wgsl): the image.
//
// `surface`: one workgroup per tile of at most 64 pixels of one block, one invocation per
// pixel: B_x = a_x ⊙ Σ_{k < k_i} U_i[x, k] c_i[k]. U_i is stored per tile as n × len, k-major,
// so the invocations read consecutive addresses; the sum runs in blocks of 16 terms.
// `background`: pixels that see the environment show its radiance along Rᵀ v (bilinear on the
// env cube).

// Mirrors `GpuBlock` in relighter.rs.
struct BlockInfo {
    n: u32,
    keep: u32,
    c_offset: u32,
    p: u32,
}

// Mirrors `GpuTile`.
struct Tile {
    block: u32,
    first: u32,
    len: u32,
    u_offset: u32,
}

// Mirrors `GpuSlot`: a surface pixel's albedo and index.
struct Slot {
    albedo: vec3<f32>,
    pixel: u32,
}

// Mirrors `GpuEnvPixel`: a background pixel's view direction and index.
struct EnvPixel {
    dir: vec3<f32>,
    pixel: u32,
}

@group(0) @binding(1) var<storage, read> blocks: array<BlockInfo>;
@group(0) @binding(2) var<storage, read> tiles: array<Tile>;
@group(0) @binding(3) var<storage, read> u: array<f32>;
@group(0) @binding(4) var<storage, read> coeffs: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> slots: array<Slot>;
@group(0) @binding(6) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> env_pixels: array<EnvPixel>;
@group(0) @binding(8) var<storage, read> env_radiance: array<vec4<f32>>;

const SUM_BLOCK: u32 = 16u;

@compute @workgroup_size(64)
fn surface(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let t = wid.x + wid.y * nwg.x;
    if t >= arrayLength(&tiles) {
        return;
    }
    let tile = tiles[t];
    let q = lid.x;
    if q >= tile.len {
        return;
    }
    let b = blocks[tile.block];
    let slot = slots[tile.first + q];
    var total = vec3<f32>(0.0);
    var k = 0u;
    loop {
        if k >= b.keep {
            break;
        }
        let end = min(k + SUM_BLOCK, b.keep);
        var part = vec3<f32>(0.0);
        for (; k < end; k++) {
            part += u[tile.u_offset + k * tile.len + q] * coeffs[b.c_offset + k].xyz;
        }
        total += part;
    }
    out[slot.pixel] = vec4<f32>(slot.albedo * total, 1.0);
}

@compute @workgroup_size(64)
fn background(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if i >= arrayLength(&env_pixels) {
        return;
    }
    let px = env_pixels[i];
    let b = cube_bilinear(rotate_back(px.dir), frame.env_r);
    var rad = vec3<f32>(0.0);
    for (var q = 0u; q < 4u; q++) {
        rad += b.w[q] * env_radiance[b.idx[q]].xyz;
    }
    out[px.pixel] = vec4<f32>(rad, 1.0);
}
