// Pass 3 (prepended with cube.wgsl and display.wgsl): the image, linear and for display.
//
// `surface`: 16 invocations per tile of at most 64 pixels of one block, TILES_PER_GROUP tiles
// per workgroup, one invocation per quad of 4 pixels:
// B_x = a_x ⊙ Σ_{k < k_i} U_i[x, k] c_i[k]. U_i is stored per tile as n × quads vec4 (the
// tile's pixels padded to a multiple of 4 with zeros), k-major, so each invocation reads one
// vec4 per basis and the invocations of a workgroup read consecutive addresses. The sum runs in
// blocks of 16 terms.
// `background`: pixels that see the environment show its radiance along Rᵀ v (bilinear on the
// env cube).

// Mirrors `GpuBlock` in relighter.rs.
struct BlockInfo {
    n: u32,
    keep: u32,
    c_offset: u32,
    p: u32,
}

// Mirrors `GpuTile`: block, first slot, pixels, offset of the tile's vec4s.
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
@group(0) @binding(3) var<storage, read> u: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> coeffs: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> slots: array<Slot>;
@group(0) @binding(6) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> env_pixels: array<EnvPixel>;
@group(0) @binding(8) var<storage, read> env_radiance: array<vec4<f32>>;

const SUM_BLOCK: u32 = 16u;
// Quads (invocations) per tile: 64 pixels.
const QUADS: u32 = 16u;

// Tiles per workgroup (pipeline-overridable): 1 on CPU adapters, so that the tile, hence its
// block's coefficients, is the same for the whole workgroup (llvmpipe then loads them once for
// all SIMD lanes); 4 on GPUs, for 64-invocation workgroups.
override TILES_PER_GROUP: u32 = 1u;

@compute @workgroup_size(16u * TILES_PER_GROUP)
fn surface(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let sub = select(lid.x / QUADS, 0u, TILES_PER_GROUP == 1u);
    let t = (wid.x + wid.y * nwg.x) * TILES_PER_GROUP + sub;
    if t >= arrayLength(&tiles) {
        return;
    }
    let tile = tiles[t];
    let b = blocks[tile.block];
    let quads = (tile.len + 3u) / 4u;
    let q = lid.x % QUADS;
    if q >= quads {
        return;
    }
    // Red, green and blue of the quad's 4 pixels.
    var r = vec4<f32>(0.0);
    var g = vec4<f32>(0.0);
    var bl = vec4<f32>(0.0);
    var at = tile.u_offset + q;
    var k = 0u;
    loop {
        if k >= b.keep {
            break;
        }
        let end = min(k + SUM_BLOCK, b.keep);
        var pr = vec4<f32>(0.0);
        var pg = vec4<f32>(0.0);
        var pb = vec4<f32>(0.0);
        for (; k < end; k++) {
            let uk = u[at];
            let c = coeffs[b.c_offset + k];
            pr += uk * c.x;
            pg += uk * c.y;
            pb += uk * c.z;
            at += quads;
        }
        r += pr;
        g += pg;
        bl += pb;
    }
    let s0 = tile.first + 4u * q;
    let left = tile.len - 4u * q;
    store_pixel(s0, vec3<f32>(r.x, g.x, bl.x));
    if left > 1u {
        store_pixel(s0 + 1u, vec3<f32>(r.y, g.y, bl.y));
    }
    if left > 2u {
        store_pixel(s0 + 2u, vec3<f32>(r.z, g.z, bl.z));
    }
    if left > 3u {
        store_pixel(s0 + 3u, vec3<f32>(r.w, g.w, bl.w));
    }
}

fn store_pixel(s: u32, v: vec3<f32>) {
    let slot = slots[s];
    let c = slot.albedo * v;
    out[slot.pixel] = vec4<f32>(c, 1.0);
    store_display(slot.pixel, c);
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
    store_display(px.pixel, rad);
}
