// Pass 1: rotate the environment and project it, L_g = V_gᵀ L (N × 3).
// Prepended with cube.wgsl.
//
// `splat`: one invocation per run of SPLAT_RUN env texels e adds their energies L_e Δω_e,
// bilinearly, at their rotated directions R d_e into the bake cubemap (`l_energy`, f32 bits in u32 atomics, cleared each
// frame). The weights sum to one, so no energy is lost at any rotation.
// `normalize`: L_j = l_energy_j / Δω_j (radiance on the bake cubemap, plain floats).
// `project`: one workgroup per 4 global basis vectors k, L_g[k] = Σ_j V_g[j, k] L_j, each
// invocation summing a strided share of j, then a tree reduction (blocked summation).

@group(0) @binding(1) var<storage, read> env_dir: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> env_energy: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> l_energy: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read> basis_q: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> solid_angle: array<f32>;
@group(0) @binding(6) var<storage, read_write> lg: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> light: array<vec4<f32>>;

fn atomic_add_f32(i: u32, v: f32) {
    var old = atomicLoad(&l_energy[i]);
    loop {
        let r = atomicCompareExchangeWeak(&l_energy[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}

// Env texels per `splat` invocation: consecutive texels (neighbours along u) that land in the
// same bilinear cell of the bake cubemap are summed before one set of atomics.
const SPLAT_RUN: u32 = 8u;

// Adds the energies `a0..a3` at the bilinear corners `idx` (r, g, b atomics each).
fn flush_corners(idx: vec4<u32>, a0: vec3<f32>, a1: vec3<f32>, a2: vec3<f32>, a3: vec3<f32>) {
    let z = vec3<f32>(0.0);
    if any(a0 != z) {
        add_rgb(idx.x, a0);
    }
    if any(a1 != z) {
        add_rgb(idx.y, a1);
    }
    if any(a2 != z) {
        add_rgb(idx.z, a2);
    }
    if any(a3 != z) {
        add_rgb(idx.w, a3);
    }
}

fn add_rgb(texel: u32, v: vec3<f32>) {
    let j = 3u * texel;
    atomic_add_f32(j, v.x);
    atomic_add_f32(j + 1u, v.y);
    atomic_add_f32(j + 2u, v.z);
}

@compute @workgroup_size(64)
fn splat(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e0 = (gid.x + gid.y * nwg.x * 64u) * SPLAT_RUN;
    if e0 >= frame.env_texels {
        return;
    }
    let e1 = min(e0 + SPLAT_RUN, frame.env_texels);
    var idx = vec4<u32>(0u);
    var a0 = vec3<f32>(0.0);
    var a1 = vec3<f32>(0.0);
    var a2 = vec3<f32>(0.0);
    var a3 = vec3<f32>(0.0);
    var pending = false;
    for (var e = e0; e < e1; e++) {
        let en = env_energy[e].xyz;
        if all(en == vec3<f32>(0.0)) {
            continue;
        }
        let b = cube_bilinear(rotate(env_dir[e].xyz), frame.cube_r);
        if !(pending && all(b.idx == idx)) {
            if pending {
                flush_corners(idx, a0, a1, a2, a3);
            }
            idx = b.idx;
            a0 = vec3<f32>(0.0);
            a1 = vec3<f32>(0.0);
            a2 = vec3<f32>(0.0);
            a3 = vec3<f32>(0.0);
            pending = true;
        }
        a0 += b.w.x * en;
        a1 += b.w.y * en;
        a2 += b.w.z * en;
        a3 += b.w.w * en;
    }
    if pending {
        flush_corners(idx, a0, a1, a2, a3);
    }
}

@compute @workgroup_size(64)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * 64u;
    if j >= frame.lights {
        return;
    }
    let e = vec3<f32>(
        bitcast<f32>(atomicLoad(&l_energy[3u * j])),
        bitcast<f32>(atomicLoad(&l_energy[3u * j + 1u])),
        bitcast<f32>(atomicLoad(&l_energy[3u * j + 2u])),
    );
    light[j] = vec4<f32>(e / solid_angle[j], 0.0);
}

const PROJECT_WG: u32 = 64u;
// Red, green and blue partial sums of the workgroup's 4 basis vectors.
var<workgroup> partial_r: array<vec4<f32>, PROJECT_WG>;
var<workgroup> partial_g: array<vec4<f32>, PROJECT_WG>;
var<workgroup> partial_b: array<vec4<f32>, PROJECT_WG>;

// One workgroup per quad of 4 global basis vectors k = 4 kq .. 4 kq + 3 (the basis is stored
// l × quads vec4s, j-major, N padded to a multiple of 4 with zero columns): each invocation
// sums a strided share of j with one vec4 load of V_g and one of L per texel, then a tree
// reduction (blocked summation).
@compute @workgroup_size(64)
fn project(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let kq = wid.x + wid.y * nwg.x;
    let quads = (frame.n_global + 3u) / 4u;
    var r = vec4<f32>(0.0);
    var g = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    if kq < quads {
        for (var j = lid.x; j < frame.lights; j += PROJECT_WG) {
            let v = basis_q[j * quads + kq];
            let l = light[j];
            r += v * l.x;
            g += v * l.y;
            b += v * l.z;
        }
    }
    partial_r[lid.x] = r;
    partial_g[lid.x] = g;
    partial_b[lid.x] = b;
    workgroupBarrier();
    for (var s = PROJECT_WG / 2u; s > 0u; s >>= 1u) {
        if lid.x < s {
            partial_r[lid.x] += partial_r[lid.x + s];
            partial_g[lid.x] += partial_g[lid.x + s];
            partial_b[lid.x] += partial_b[lid.x + s];
        }
        workgroupBarrier();
    }
    if lid.x < 4u && kq < quads {
        let k = 4u * kq + lid.x;
        if k < frame.n_global {
            lg[k] = vec4<f32>(partial_r[0][lid.x], partial_g[0][lid.x], partial_b[0][lid.x], 0.0);
        }
    }
}
