// Pass 2 (prepended with cube.wgsl): per block, c_i = W_i L_g (k_i × 3) over the first k_i
// (kept) local bases. The rows of all blocks form one list in block order (row g is
// coefficient g, so block i's rows start at its c_offset); tiles of up to 64 consecutive rows
// (across blocks, so every invocation has work) are stored N × quads vec4s, m-major, where a
// quad is 4 consecutive rows (the last one padded with zeros): one invocation per quad reads
// one vec4 per global basis, and the invocations of a workgroup read consecutive addresses.
// L_g[m] is the same for every invocation. Entry points `block_coeffs` (L_g in a uniform
// binding, N ≤ LG_UNIFORM) and `block_coeffs_storage` (any N).

// Mirrors `GpuBlock` in relighter.rs.
struct BlockInfo {
    n: u32,
    keep: u32,
    c_offset: u32,
    p: u32,
}

// Mirrors `GpuTile`: unused, first row, rows, offset of the tile's vec4s.
struct WTile {
    unused: u32,
    first: u32,
    count: u32,
    w_offset: u32,
}

@group(0) @binding(1) var<storage, read> blocks: array<BlockInfo>;
@group(0) @binding(2) var<storage, read> wtiles: array<WTile>;
@group(0) @binding(3) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> lg: array<vec4<f32>>;
// The same L_g as a uniform binding (its first 64 KiB): `block_coeffs` reads it, for
// N ≤ LG_UNIFORM; every invocation reads the same L_g[m], which a uniform buffer serves best
// (on llvmpipe a scalar load where a storage read loops over the SIMD lanes).
const LG_UNIFORM: u32 = 4096u;
@group(0) @binding(7) var<uniform> lg_u: array<vec4<f32>, LG_UNIFORM>;
@group(0) @binding(5) var<storage, read_write> coeffs: array<vec4<f32>>;
// Block of each row, padded with the last block to a multiple of 4 rows.
@group(0) @binding(6) var<storage, read> row_block: array<vec4<u32>>;

const SUM_BLOCK: u32 = 16u;

// Whether row `g` (of block `bi`) is among its block's kept bases.
fn kept(g: u32, bi: u32) -> bool {
    let b = blocks[bi];
    return g - b.c_offset < b.keep;
}

// Tiles per workgroup (pipeline-overridable): 1 on CPU adapters (llvmpipe), 4 on GPUs, for
// 64-invocation workgroups.
override TILES_PER_GROUP: u32 = 1u;

// The tile of an invocation: TILES_PER_GROUP tiles of 16 invocations per workgroup (with one,
// the tile depends on the workgroup alone).
fn group_tile(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    let sub = select(lid.x / 16u, 0u, TILES_PER_GROUP == 1u);
    return (wid.x + wid.y * nwg.x) * TILES_PER_GROUP + sub;
}

// A quad of 4 consecutive rows of a tile: where its W starts, its stride, its first row and
// how many of its rows exist; `live` is false when the quad is outside the tile or none of its
// rows is kept.
struct Quad {
    at: u32,
    stride: u32,
    g0: u32,
    left: u32,
    live: bool,
}

fn quad_of(t: u32, q: u32) -> Quad {
    var out = Quad(0u, 0u, 0u, 0u, false);
    if t >= arrayLength(&wtiles) {
        return out;
    }
    let tile = wtiles[t];
    let quads = (tile.count + 3u) / 4u;
    if q >= quads {
        return out;
    }
    out.at = tile.w_offset + q;
    out.stride = quads;
    out.g0 = tile.first + 4u * q;
    out.left = tile.count - 4u * q;
    let rb = row_block[out.g0 / 4u];
    let g0 = out.g0;
    let left = out.left;
    // Rows past a block's truncation are not needed this frame; a quad with none kept is
    // skipped (one with some kept computes all four: the extra rows are never read).
    out.live = kept(g0, rb.x) || (left > 1u && kept(g0 + 1u, rb.y))
        || (left > 2u && kept(g0 + 2u, rb.z)) || (left > 3u && kept(g0 + 3u, rb.w));
    return out;
}

// Writes the quad's coefficients (red, green and blue of its 4 rows).
fn store_quad(qd: Quad, r: vec4<f32>, g: vec4<f32>, bl: vec4<f32>) {
    coeffs[qd.g0] = vec4<f32>(r.x, g.x, bl.x, 0.0);
    if qd.left > 1u {
        coeffs[qd.g0 + 1u] = vec4<f32>(r.y, g.y, bl.y, 0.0);
    }
    if qd.left > 2u {
        coeffs[qd.g0 + 2u] = vec4<f32>(r.z, g.z, bl.z, 0.0);
    }
    if qd.left > 3u {
        coeffs[qd.g0 + 3u] = vec4<f32>(r.w, g.w, bl.w, 0.0);
    }
}

// N ≤ LG_UNIFORM: L_g from the uniform binding.
@compute @workgroup_size(16u * TILES_PER_GROUP)
fn block_coeffs(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let qd = quad_of(group_tile(wid, nwg, lid), lid.x % 16u);
    if !qd.live {
        return;
    }
    let n_global = frame.n_global;
    var r = vec4<f32>(0.0);
    var g = vec4<f32>(0.0);
    var bl = vec4<f32>(0.0);
    var at = qd.at;
    var m = 0u;
    loop {
        if m >= n_global {
            break;
        }
        let end = min(m + SUM_BLOCK, n_global);
        var pr = vec4<f32>(0.0);
        var pg = vec4<f32>(0.0);
        var pb = vec4<f32>(0.0);
        for (; m < end; m++) {
            let wm = w[at];
            let l = lg_u[m];
            pr += wm * l.x;
            pg += wm * l.y;
            pb += wm * l.z;
            at += qd.stride;
        }
        r += pr;
        g += pg;
        bl += pb;
    }
    store_quad(qd, r, g, bl);
}

// Any N: L_g from the storage binding.
@compute @workgroup_size(16u * TILES_PER_GROUP)
fn block_coeffs_storage(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let qd = quad_of(group_tile(wid, nwg, lid), lid.x % 16u);
    if !qd.live {
        return;
    }
    let n_global = frame.n_global;
    var r = vec4<f32>(0.0);
    var g = vec4<f32>(0.0);
    var bl = vec4<f32>(0.0);
    var at = qd.at;
    var m = 0u;
    loop {
        if m >= n_global {
            break;
        }
        let end = min(m + SUM_BLOCK, n_global);
        var pr = vec4<f32>(0.0);
        var pg = vec4<f32>(0.0);
        var pb = vec4<f32>(0.0);
        for (; m < end; m++) {
            let wm = w[at];
            let l = lg[m];
            pr += wm * l.x;
            pg += wm * l.y;
            pb += wm * l.z;
            at += qd.stride;
        }
        r += pr;
        g += pg;
        bl += pb;
    }
    store_quad(qd, r, g, bl);
}
