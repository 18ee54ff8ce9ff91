// Pass 1: rotate the environment and project it, L_g = V_gᵀ L (N × 3).
// Prepended with cube.wgsl and light_atomic_cas.wgsl or light_atomic_f32.wgsl (the
// `l_energy` accumulator, `energy_add`, `energy_load`).
//
// `splat`: one invocation per run of SPLAT_RUN env texels e adds their energies L_e Δω_e,
// bilinearly, at their rotated directions R d_e into the bake cubemap (`l_energy`, atomics,
// cleared each frame). The weights sum to one, so no energy is lost at any rotation.
// `normalize`: L_j = l_energy_j / Δω_j (radiance on the bake cubemap, plain floats).
// `project`: one workgroup per 4 global basis vectors k, L_g[k] = Σ_j V_g[j, k] L_j, each
// invocation summing a strided share of j, then a tree reduction (blocked summation);
// `project_serial` (CPU adapters): the same sums without barriers, one invocation per 4 k.
// `project_gather`: for a model whose V_g selects lit lights (`basis_q` then holds their texel
// indices as u32 bits, 4 per vec4), L_g[k] = L_{lit[k]}.

@group(0) @binding(2) var<storage, read> env_energy: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> basis_q: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> solid_angle: array<f32>;
@group(0) @binding(6) var<storage, read_write> lg: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> light: array<vec4<f32>>;
// render::env::seam_table of the bake cubemap: the texel at (face, u, v), u, v ∈ [−1, R], at
// (face · (R + 2) + v + 1) · (R + 2) + u + 1, continued across face edges as texel_at does.
@group(0) @binding(8) var<storage, read> seam: array<u32>;

// cube_bilinear on the bake cubemap with its corners from `seam` (no branches).
fn bake_bilinear(d: vec3<f32>) -> Bilinear {
    let r = frame.cube_r;
    let c = cube_cell(d, r);
    // x0 + 1 and y0 + 1 in [0, R], so no index leaves the table.
    let w = r + 2u;
    let row0 = (c.face * w + u32(c.y0 + 1)) * w + u32(c.x0 + 1);
    return Bilinear(
        vec4<u32>(seam[row0], seam[row0 + 1u], seam[row0 + w], seam[row0 + w + 1u]),
        cell_weights(c),
    );
}

// Env texels per `splat` invocation: a run along u of one env-cube row (the whole row when
// env_r ≤ SPLAT_RUN). Consecutive texels of a run that land in the same bilinear cell of the
// bake cubemap are summed in registers; when the cell changes, the corners the new cell shares
// with the old one carry their sums over, and only the others are added to `l_energy`.
const SPLAT_RUN: u32 = 64u;
// Runs are numbered rows fastest, so neighbouring invocations (SIMD lanes) take neighbouring
// rows: they change cells at about the same texels, and a SIMD group flushes about as often as
// one lane. With SPLAT_SPREAD (the compare-exchange accumulator) invocations k and k + 1 take
// runs 1/SPLAT_LANES of all runs apart instead, far apart on the sphere, so the lanes of one
// SIMD group never add to the same bake texel at once (each such conflict costs a retry of
// the loop; a float atomicAdd has none).
const SPLAT_LANES: u32 = 8u;

fn add_rgb(texel: u32, v: vec3<f32>) {
    let j = 3u * texel;
    energy_add(j, v.x);
    energy_add(j + 1u, v.y);
    energy_add(j + 2u, v.z);
}

// Adds `v` at `texel` unless it is zero or `carried` (moved into the next cell's sums).
fn flush_unless(texel: u32, v: vec3<f32>, carried: bool) {
    if !carried && any(v != vec3<f32>(0.0)) {
        add_rgb(texel, v);
    }
}

// The first corner of `idx` that is `t`, or 4 when none is.
fn first_match(t: u32, idx: vec4<u32>) -> u32 {
    return select(select(select(select(4u, 3u, t == idx.w), 2u, t == idx.z), 1u, t == idx.y), 0u, t == idx.x);
}

// The sum of the old corners' values `a0..a3` whose first match `m` in the new cell is `c`.
fn carried(c: u32, m: vec4<u32>, a0: vec3<f32>, a1: vec3<f32>, a2: vec3<f32>, a3: vec3<f32>) -> vec3<f32> {
    let z = vec3<f32>(0.0);
    return select(z, a0, m.x == c) + select(z, a1, m.y == c) + select(z, a2, m.z == c)
        + select(z, a3, m.w == c);
}

@compute @workgroup_size(64)
fn splat(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let er = frame.env_r;
    let runs_per_row = (er + SPLAT_RUN - 1u) / SPLAT_RUN;
    let runs = 6u * er * runs_per_row;
    let stride = (runs + SPLAT_LANES - 1u) / SPLAT_LANES;
    var run = i;
    if SPLAT_SPREAD {
        run = (i % SPLAT_LANES) * stride + i / SPLAT_LANES;
    }
    if i >= SPLAT_LANES * stride || run >= runs {
        return;
    }
    // Rows fastest: without the spread, neighbouring lanes take neighbouring rows.
    let row = run % (6u * er);
    let u0 = (run / (6u * er)) * SPLAT_RUN;
    let e0 = row * er + u0;
    let e1 = row * er + min(u0 + SPLAT_RUN, er);
    let z = vec3<f32>(0.0);
    var idx = vec4<u32>(0u);
    var a0 = z;
    var a1 = z;
    var a2 = z;
    var a3 = z;
    var pending = false;
    // The env texel (face, u, v) lies along face_direction(face, s_u, t_v), affine in s_u: its
    // turned direction is p0 + s_u ps (not normalised; direction_to_face needs no length).
    let face = row / er;
    let erf = f32(er);
    let t = 2.0 * (f32(row - face * er) + 0.5) / erf - 1.0;
    let p0 = rotate(face_direction(face, 0.0, t));
    let ps = rotate(face_direction(face, 1.0, t) - face_direction(face, 0.0, t));
    for (var e = e0; e < e1; e++) {
        let en = env_energy[e].xyz;
        if all(en == z) {
            continue;
        }
        let su = 2.0 * (f32(e - row * er) + 0.5) / erf - 1.0;
        let b = bake_bilinear(p0 + su * ps);
        if !(pending && all(b.idx == idx)) {
            var n0 = z;
            var n1 = z;
            var n2 = z;
            var n3 = z;
            if pending {
                let m = vec4<u32>(
                    first_match(idx.x, b.idx),
                    first_match(idx.y, b.idx),
                    first_match(idx.z, b.idx),
                    first_match(idx.w, b.idx),
                );
                n0 = carried(0u, m, a0, a1, a2, a3);
                n1 = carried(1u, m, a0, a1, a2, a3);
                n2 = carried(2u, m, a0, a1, a2, a3);
                n3 = carried(3u, m, a0, a1, a2, a3);
                flush_unless(idx.x, a0, m.x < 4u);
                flush_unless(idx.y, a1, m.y < 4u);
                flush_unless(idx.z, a2, m.z < 4u);
                flush_unless(idx.w, a3, m.w < 4u);
            }
            idx = b.idx;
            a0 = n0;
            a1 = n1;
            a2 = n2;
            a3 = n3;
            pending = true;
        }
        a0 += b.w.x * en;
        a1 += b.w.y * en;
        a2 += b.w.z * en;
        a3 += b.w.w * en;
    }
    if pending {
        flush_unless(idx.x, a0, false);
        flush_unless(idx.y, a1, false);
        flush_unless(idx.z, a2, false);
        flush_unless(idx.w, a3, false);
    }
}

@compute @workgroup_size(64)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * 64u;
    if j >= frame.lights {
        return;
    }
    let e = vec3<f32>(
        energy_load(3u * j),
        energy_load(3u * j + 1u),
        energy_load(3u * j + 2u),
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

// Blocked summation of `project_serial`: terms per partial sum.
const PROJECT_BLOCK: u32 = 64u;

// `project` without workgroup barriers, for CPU adapters (llvmpipe runs a barrier by switching
// every SIMD group of the workgroup): one invocation per quad kq of 4 basis vectors sums all j
// itself, in blocks of PROJECT_BLOCK terms. One SIMD group (8 invocations) per workgroup.
@compute @workgroup_size(8)
fn project_serial(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let kq = gid.x + gid.y * nwg.x * 8u;
    let quads = (frame.n_global + 3u) / 4u;
    if kq >= quads {
        return;
    }
    var r = vec4<f32>(0.0);
    var g = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    var j = 0u;
    loop {
        if j >= frame.lights {
            break;
        }
        let end = min(j + PROJECT_BLOCK, frame.lights);
        var pr = vec4<f32>(0.0);
        var pg = vec4<f32>(0.0);
        var pb = vec4<f32>(0.0);
        for (; j < end; j++) {
            let v = basis_q[j * quads + kq];
            let l = light[j];
            pr += v * l.x;
            pg += v * l.y;
            pb += v * l.z;
        }
        r += pr;
        g += pg;
        b += pb;
    }
    for (var q = 0u; q < 4u; q++) {
        let k = 4u * kq + q;
        if k < frame.n_global {
            lg[k] = vec4<f32>(r[q], g[q], b[q], 0.0);
        }
    }
}

// `project` for a selection basis: one invocation per k copies L at the k-th lit texel.
@compute @workgroup_size(64)
fn project_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * 64u;
    if k >= frame.n_global {
        return;
    }
    let j = bitcast<u32>(basis_q[k / 4u][k % 4u]);
    lg[k] = vec4<f32>(light[j].xyz, 0.0);
}
