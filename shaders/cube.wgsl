// Shared by light.wgsl and pixels.wgsl (prepended to them): the frame uniform and the cube-map
// geometry of the cubemap crate. Faces +X −X +Y −Y +Z −Z; texel j = face·R² + v·R + u; face
// coordinates (s, t) ∈ [−1, 1] in the OpenGL/Vulkan cube-map convention.

// Per-frame uniform (96 bytes); mirrors `FrameUniform` in relighter.rs field by field.
struct Frame {
    // Columns of the environment rotation R (light from d comes from R d).
    rot0: vec4<f32>,
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    // Bake cubemap resolution R (l = 6 R²).
    cube_r: u32,
    // Env cube resolution.
    env_r: u32,
    // Env cube texel count, 6 env_r².
    env_texels: u32,
    // Global basis count N.
    n_global: u32,
    // Light count l.
    lights: u32,
    // Image size.
    width: u32,
    height: u32,
    // Exposure factor 2^EV.
    exposure: f32,
    // 0 = ACES, 1 = Reinhard, 2 = none.
    tonemap: u32,
    // Row pitch of the display buffer in pixels (display.wgsl).
    display_pitch: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> frame: Frame;

fn rotate(d: vec3<f32>) -> vec3<f32> {
    return frame.rot0.xyz * d.x + frame.rot1.xyz * d.y + frame.rot2.xyz * d.z;
}

fn rotate_back(d: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(frame.rot0.xyz, d), dot(frame.rot1.xyz, d), dot(frame.rot2.xyz, d));
}

struct FaceCoord {
    face: u32,
    s: f32,
    t: f32,
}

// Twin of cubemap::direction_to_face, without branches (SIMD lanes on different faces
// take no divergent paths): the same comparisons pick the major axis, and s and t are the same
// quotients, so the results are bit for bit those of the branching form.
fn direction_to_face(d: vec3<f32>) -> FaceCoord {
    let a = abs(d);
    let xm = a.x >= a.y && a.x >= a.z;
    let ym = !xm && a.y >= a.z;
    let pos = select(select(d.z > 0.0, d.y > 0.0, ym), d.x > 0.0, xm);
    let axis = select(select(2u, 1u, ym), 0u, xm);
    let face = 2u * axis + select(1u, 0u, pos);
    let ma = select(select(a.z, a.y, ym), a.x, xm);
    // s numerator: −z, z | x, x | x, −x; t numerator: −y, −y | z, −z | −y, −y.
    let sn = select(select(select(-d.x, d.x, pos), d.x, ym), select(d.z, -d.z, pos), xm);
    let tn = select(-d.y, select(-d.z, d.z, pos), ym);
    return FaceCoord(face, sn / ma, tn / ma);
}

// Twin of cubemap::face_direction (unnormalised).
fn face_direction(face: u32, s: f32, t: f32) -> vec3<f32> {
    switch face {
        case 0u: { return vec3<f32>(1.0, -t, -s); }
        case 1u: { return vec3<f32>(-1.0, -t, s); }
        case 2u: { return vec3<f32>(s, 1.0, t); }
        case 3u: { return vec3<f32>(s, -1.0, -t); }
        case 4u: { return vec3<f32>(s, -t, 1.0); }
        default: { return vec3<f32>(-s, -t, -1.0); }
    }
}

// Twin of Cubemap::texel_of on a cube of resolution r.
fn texel_of(d: vec3<f32>, r: u32) -> u32 {
    let fc = direction_to_face(d);
    let rf = f32(r);
    let u = min(u32((fc.s + 1.0) * 0.5 * rf), r - 1u);
    let v = min(u32((fc.t + 1.0) * 0.5 * rf), r - 1u);
    return (fc.face * r + v) * r + u;
}

struct Bilinear {
    idx: vec4<u32>,
    w: vec4<f32>,
}

// Texel (u, v) of `face`, or, beyond the face, the texel of the adjacent face that holds the
// virtual centre (u, v).
fn texel_at(face: u32, u: i32, v: i32, r: u32) -> u32 {
    let ri = i32(r);
    if u >= 0 && u < ri && v >= 0 && v < ri {
        return (face * r + u32(v)) * r + u32(u);
    }
    let rf = f32(r);
    let s = 2.0 * (f32(u) + 0.5) / rf - 1.0;
    let t = 2.0 * (f32(v) + 0.5) / rf - 1.0;
    return texel_of(face_direction(face, s, t), r);
}

// The bilinear cell of direction d on a cube of resolution r: its face, the texel (x0, y0) of
// its lower corner (each in [-1, r - 1]) and the fractions (fx, fy) towards the next texel.
struct Cell {
    face: u32,
    x0: i32,
    y0: i32,
    fx: f32,
    fy: f32,
}

fn cube_cell(d: vec3<f32>, r: u32) -> Cell {
    let fc = direction_to_face(d);
    let rf = f32(r);
    let x = (fc.s + 1.0) * 0.5 * rf - 0.5;
    let y = (fc.t + 1.0) * 0.5 * rf - 0.5;
    let xf = floor(x);
    let yf = floor(y);
    return Cell(fc.face, i32(xf), i32(yf), x - xf, y - yf);
}

// The bilinear weights of a cell's corners (x0, y0), (x0 + 1, y0), (x0, y0 + 1),
// (x0 + 1, y0 + 1); they sum to one.
fn cell_weights(c: Cell) -> vec4<f32> {
    return vec4<f32>((1.0 - c.fx) * (1.0 - c.fy), c.fx * (1.0 - c.fy), (1.0 - c.fx) * c.fy, c.fx * c.fy);
}

// Twin of render::env::seamless_bilinear on a cube of resolution r: the four texel centres
// around d, continued across face edges; the weights sum to one.
fn cube_bilinear(d: vec3<f32>, r: u32) -> Bilinear {
    let c = cube_cell(d, r);
    return Bilinear(
        vec4<u32>(
            texel_at(c.face, c.x0, c.y0, r),
            texel_at(c.face, c.x0 + 1, c.y0, r),
            texel_at(c.face, c.x0, c.y0 + 1, r),
            texel_at(c.face, c.x0 + 1, c.y0 + 1, r),
        ),
        cell_weights(c),
    );
}
