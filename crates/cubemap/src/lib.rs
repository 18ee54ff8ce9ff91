//! The light domain: a cubemap of `l = 6 R²` texels with exact solid angles (docs/design.md §3).
//!
//! Faces are ordered +X, −X, +Y, −Y, +Z, −Z; each face has `R × R` texels, row `v` (0 at the
//! top of the face) and column `u`. The light index of texel `(face, v, u)` is
//! `face·R² + v·R + u`. Face coordinates `s, t ∈ [−1, 1]` follow the OpenGL/Vulkan cube-map
//! convention, so a GPU cube texture and this module agree:
//!
//! | face | direction (unnormalised) |
//! |------|--------------------------|
//! | +X   | ( 1, −t, −s)             |
//! | −X   | (−1, −t,  s)             |
//! | +Y   | ( s,  1,  t)             |
//! | −Y   | ( s, −1, −t)             |
//! | +Z   | ( s, −t,  1)             |
//! | −Z   | (−s, −t, −1)             |
//!
//! with `s = 2(u + ½)/R − 1` and `t = 2(v + ½)/R − 1` at texel centres.
//!
//! The solid angle of a texel is the exact area of its projection on the unit sphere,
//! computed from the closed form `A(x, y) = atan2(x y, √(x² + y² + 1))` of the solid angle
//! subtended by the rectangle `[0, x] × [0, y]` of the plane at unit distance; the texel's
//! solid angle is the signed sum of `A` over its four corners, and `Σ Δω = 4π` to f64 precision.

use glam::DVec3;

/// Number of cube faces.
pub const FACES: usize = 6;

/// A cubemap light domain of resolution `R` with cached texel directions and solid angles.
#[derive(Clone, Debug)]
pub struct Cubemap {
    r: usize,
    directions: Vec<DVec3>,
    solid_angles: Vec<f64>,
}

/// Solid angle of the rectangle `[0, x] × [0, y]` on the plane at unit distance.
fn corner_area(x: f64, y: f64) -> f64 {
    (x * y).atan2((x * x + y * y + 1.0).sqrt())
}

/// Unnormalised direction of face coordinates `(s, t)` on `face`.
pub fn face_direction(face: usize, s: f64, t: f64) -> DVec3 {
    match face {
        0 => DVec3::new(1.0, -t, -s),
        1 => DVec3::new(-1.0, -t, s),
        2 => DVec3::new(s, 1.0, t),
        3 => DVec3::new(s, -1.0, -t),
        4 => DVec3::new(s, -t, 1.0),
        _ => DVec3::new(-s, -t, -1.0),
    }
}

/// Face and face coordinates `(s, t) ∈ [−1, 1]²` of a (non-zero) direction: the inverse of
/// [`face_direction`].
pub fn direction_to_face(d: DVec3) -> (usize, f64, f64) {
    let a = d.abs();
    if a.x >= a.y && a.x >= a.z {
        if d.x > 0.0 {
            (0, -d.z / a.x, -d.y / a.x)
        } else {
            (1, d.z / a.x, -d.y / a.x)
        }
    } else if a.y >= a.z {
        if d.y > 0.0 {
            (2, d.x / a.y, d.z / a.y)
        } else {
            (3, d.x / a.y, -d.z / a.y)
        }
    } else if d.z > 0.0 {
        (4, d.x / a.z, -d.y / a.z)
    } else {
        (5, -d.x / a.z, -d.y / a.z)
    }
}

impl Cubemap {
    /// A cubemap with `r × r` texels per face. `r` must be at least 1.
    pub fn new(r: usize) -> Self {
        let r = r.max(1);
        let mut directions = Vec::with_capacity(FACES * r * r);
        let mut solid_angles = Vec::with_capacity(FACES * r * r);
        let edge = |i: usize| 2.0 * i as f64 / r as f64 - 1.0;
        for face in 0..FACES {
            for v in 0..r {
                for u in 0..r {
                    let (s, t) = (edge(u) + 1.0 / r as f64, edge(v) + 1.0 / r as f64);
                    directions.push(face_direction(face, s, t).normalize());
                    let (s0, s1, t0, t1) = (edge(u), edge(u + 1), edge(v), edge(v + 1));
                    let omega = corner_area(s1, t1) - corner_area(s0, t1) - corner_area(s1, t0)
                        + corner_area(s0, t0);
                    solid_angles.push(omega);
                }
            }
        }
        Self {
            r,
            directions,
            solid_angles,
        }
    }

    /// Texels per face edge, `R`.
    pub fn r(&self) -> usize {
        self.r
    }

    /// Number of texels, `l = 6 R²`.
    pub fn lights(&self) -> usize {
        FACES * self.r * self.r
    }

    /// Light index of texel `(face, v, u)`.
    pub fn index(&self, face: usize, v: usize, u: usize) -> usize {
        (face * self.r + v) * self.r + u
    }

    /// Unit direction of the centre of texel `j`.
    pub fn direction(&self, j: usize) -> DVec3 {
        self.directions[j]
    }

    /// All texel-centre directions, indexed by light index.
    pub fn directions(&self) -> &[DVec3] {
        &self.directions
    }

    /// Exact solid angle `Δω_j` of texel `j` in steradians.
    pub fn solid_angle(&self, j: usize) -> f64 {
        self.solid_angles[j]
    }

    /// All texel solid angles, indexed by light index.
    pub fn solid_angles(&self) -> &[f64] {
        &self.solid_angles
    }

    /// Unit direction through the point `(a, b) ∈ [0, 1)²` of texel `j` (for stratified
    /// sub-texel sampling; `(½, ½)` is the centre).
    pub fn sample_direction(&self, j: usize, a: f64, b: f64) -> DVec3 {
        let r2 = self.r * self.r;
        let face = j / r2;
        let v = (j % r2) / self.r;
        let u = j % self.r;
        let s = 2.0 * (u as f64 + a) / self.r as f64 - 1.0;
        let t = 2.0 * (v as f64 + b) / self.r as f64 - 1.0;
        face_direction(face, s, t).normalize()
    }

    /// Exact solid angle of the part `[u + a0, u + a1] × [v + b0, v + b1]` of texel `j`
    /// (fractions of the texel, `0 ≤ a0 < a1 ≤ 1`); the parts of a partition of the texel
    /// sum to [`Cubemap::solid_angle`].
    pub fn sub_solid_angle(&self, j: usize, a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
        let r2 = self.r * self.r;
        let v = (j % r2) / self.r;
        let u = j % self.r;
        let r = self.r as f64;
        let s = |a: f64| 2.0 * (u as f64 + a) / r - 1.0;
        let t = |b: f64| 2.0 * (v as f64 + b) / r - 1.0;
        corner_area(s(a1), t(b1)) - corner_area(s(a0), t(b1)) - corner_area(s(a1), t(b0))
            + corner_area(s(a0), t(b0))
    }

    /// Texel containing direction `d`.
    pub fn texel_of(&self, d: DVec3) -> usize {
        let (face, s, t) = direction_to_face(d);
        let to_texel = |c: f64| (((c + 1.0) * 0.5 * self.r as f64) as usize).min(self.r - 1);
        self.index(face, to_texel(t), to_texel(s))
    }

    /// Bilinear interpolation weights of direction `d` over the four nearest texel centres of
    /// its face (clamped at face edges). The weights sum to one.
    pub fn bilinear(&self, d: DVec3) -> [(usize, f64); 4] {
        let (face, s, t) = direction_to_face(d);
        let r = self.r as f64;
        let x = ((s + 1.0) * 0.5 * r - 0.5).clamp(0.0, r - 1.0);
        let y = ((t + 1.0) * 0.5 * r - 0.5).clamp(0.0, r - 1.0);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.r - 1), (y0 + 1).min(self.r - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        [
            (self.index(face, y0, x0), (1.0 - fx) * (1.0 - fy)),
            (self.index(face, y0, x1), fx * (1.0 - fy)),
            (self.index(face, y1, x0), (1.0 - fx) * fy),
            (self.index(face, y1, x1), fx * fy),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solid_angles_sum_to_four_pi() {
        for r in [1, 2, 3, 16, 32, 64] {
            let c = Cubemap::new(r);
            let sum: f64 = c.solid_angles().iter().sum();
            assert!(
                (sum - 4.0 * std::f64::consts::PI).abs() < 1e-12,
                "R={r}: {sum}"
            );
            assert!(c.solid_angles().iter().all(|&w| w > 0.0));
        }
    }

    #[test]
    fn texel_of_inverts_direction() {
        let c = Cubemap::new(8);
        for j in 0..c.lights() {
            assert_eq!(c.texel_of(c.direction(j)), j);
            let w = c.bilinear(c.direction(j));
            let at_j: f64 = w.iter().filter(|(k, _)| *k == j).map(|(_, w)| w).sum();
            assert!((at_j - 1.0).abs() < 1e-9, "texel {j}: {w:?}");
        }
    }

    #[test]
    fn sub_texel_solid_angles_partition_the_texel() {
        let c = Cubemap::new(5);
        for j in [0, 7, 31, 149] {
            let mut sum = 0.0;
            for a in 0..3 {
                for b in 0..2 {
                    let (a0, a1) = (a as f64 / 3.0, (a + 1) as f64 / 3.0);
                    let (b0, b1) = (b as f64 / 2.0, (b + 1) as f64 / 2.0);
                    sum += c.sub_solid_angle(j, a0, a1, b0, b1);
                }
            }
            assert!((sum - c.solid_angle(j)).abs() < 1e-14, "texel {j}");
        }
    }

    #[test]
    fn faces_point_where_named() {
        let c = Cubemap::new(1);
        let axes = [
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
        ];
        for (face, axis) in axes.iter().enumerate() {
            assert!(c.direction(face).dot(*axis) > 0.999_999);
        }
    }

    #[test]
    fn centre_texel_solid_angle_matches_small_area_limit() {
        // A texel at the face centre of a fine cubemap subtends ≈ (2/R)² sr.
        let r = 256;
        let c = Cubemap::new(r);
        let j = c.index(4, r / 2, r / 2);
        let approx = (2.0 / r as f64).powi(2);
        assert!((c.solid_angle(j) / approx - 1.0).abs() < 1e-4);
    }
}
