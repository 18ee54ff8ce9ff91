// Pass 2 (prepended with cube.wgsl): per block, c_i = W_i L_g (k_i × 3) over the first k_i
// (kept) local bases. The rows of all blocks form one list in block order (row g is
// coefficient g, so block i's rows start at its c_offset); tiles of up to 64 consecutive rows
// (across blocks, so every invocation has work) are stored N × count, m-major, so the
// invocations of a workgroup, one per row, read consecutive addresses.

// Mirrors `GpuBlock` in relighter.rs.
struct BlockInfo {
    n: u32,
    keep: u32,
    c_offset: u32,
    p: u32,
}

// Mirrors `GpuTile`: unused, first row, rows, offset of the tile's floats.
struct WTile {
    unused: u32,
    first: u32,
    count: u32,
    w_offset: u32,
}

@group(0) @binding(1) var<storage, read> blocks: array<BlockInfo>;
@group(0) @binding(2) var<storage, read> wtiles: array<WTile>;
@group(0) @binding(3) var<storage, read> w: array<f32>;
@group(0) @binding(4) var<storage, read> lg: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> coeffs: array<vec4<f32>>;
// Block of each row.
@group(0) @binding(6) var<storage, read> row_block: array<u32>;

const SUM_BLOCK: u32 = 16u;

@compute @workgroup_size(64)
fn block_coeffs(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let t = wid.x + wid.y * nwg.x;
    if t >= arrayLength(&wtiles) {
        return;
    }
    let tile = wtiles[t];
    let r = lid.x;
    if r >= tile.count {
        return;
    }
    let g = tile.first + r;
    let b = blocks[row_block[g]];
    if g - b.c_offset >= b.keep {
        return;
    }
    let n_global = frame.n_global;
    var total = vec3<f32>(0.0);
    var m = 0u;
    loop {
        if m >= n_global {
            break;
        }
        let end = min(m + SUM_BLOCK, n_global);
        var part = vec3<f32>(0.0);
        for (; m < end; m++) {
            part += w[tile.w_offset + m * tile.count + r] * lg[m].xyz;
        }
        total += part;
    }
    coeffs[g] = vec4<f32>(total, 0.0);
}
