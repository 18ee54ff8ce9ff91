//! Direction bundles: up to 64 occlusion rays that share one direction (a light sample's) from
//! nearby surface points, traced together through the CWBVH.
//!
//! A PRT bake traces every light direction from every visible point, so the rays of one
//! direction from one packet of neighbouring pixels are parallel and close, as in a shadow map.
//! The bundle walks the tree once for all of them, eight rays to an AVX2 register: each node's
//! quantised child planes are decoded and scaled by the shared inverse direction once, each
//! leaf triangle's edges, normal and determinant are computed once, and only the
//! origin-dependent part of the slab and triangle tests is done per ray. The rays that reach a
//! child travel on as a 64-bit mask, and a ray stops taking part as soon as it is blocked.
//!
//! **Exactness.** Every ray does the very node and triangle tests that obvhs's single-ray
//! traversal (`CwBvh::ray_traverse_miss` with `Triangle::intersect`) does for it, lane for lane
//! the same IEEE operations in the same order (no fused multiply-adds, as in the baseline build
//! of obvhs and glam), and "blocked" is an existence query (some leaf reached through passing
//! box tests holds a triangle that passes), which the visiting order cannot change. So each
//! ray's answer is bit for bit [`Bvh::occluded`]'s; the tests here and in `baker` check that.
//! Without AVX2 (or off x86-64) the rays go one by one through [`Bvh::occluded`].

use glam::Vec3A;

use super::Bvh;

/// Largest number of rays in one bundle (the width of its masks).
pub(crate) const BUNDLE: usize = 64;

/// The origins of a bundle's rays in the BVH's units, as lanes.
#[derive(Clone, Debug)]
#[repr(C, align(32))]
pub(crate) struct Origins {
    x: [f32; BUNDLE],
    y: [f32; BUNDLE],
    z: [f32; BUNDLE],
    len: usize,
}

/// Per-thread state of bundle tracing: the traversal stack of `(node, rays)` entries.
#[derive(Default)]
pub(crate) struct BundleScratch {
    stack: Vec<(u32, u64)>,
}

impl Bvh {
    /// The bundle of world-space `origins` (at most [`BUNDLE`]; more are ignored).
    pub(crate) fn bundle_origins(&self, origins: &[Vec3A]) -> Origins {
        let mut o = Origins {
            x: [0.0; BUNDLE],
            y: [0.0; BUNDLE],
            z: [0.0; BUNDLE],
            len: origins.len().min(BUNDLE),
        };
        for (r, &p) in origins.iter().take(BUNDLE).enumerate() {
            // As `Bvh::occluded` scales its ray's origin.
            let s = p * self.unit;
            (o.x[r], o.y[r], o.z[r]) = (s.x, s.y, s.z);
        }
        o
    }

    /// Bit `r` of the result is set where the ray from origin `r` along unit `dir` hits
    /// anything, for the rays whose bit is set in `active` (the others read 0). Each bit is
    /// what [`Bvh::occluded`] answers for that ray.
    pub(crate) fn occluded_bundle(
        &self,
        origins: &Origins,
        dir: Vec3A,
        active: u64,
        scratch: &mut BundleScratch,
    ) -> u64 {
        let active = active & mask_below(origins.len);
        if active == 0 || self.cw.nodes.is_empty() {
            return 0;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the CPU was detected to have AVX2.
            return unsafe { avx2::traverse(self, origins, dir, active, &mut scratch.stack) };
        }
        let _ = scratch;
        let mut blocked = 0;
        for r in bits(active) {
            let o = Vec3A::new(origins.x[r], origins.y[r], origins.z[r]) / self.unit;
            blocked |= (self.occluded(o, dir) as u64) << r;
        }
        blocked
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _CMP_GE_OQ, _CMP_LE_OQ, _mm256_add_ps, _mm256_and_ps, _mm256_cmp_ps,
        _mm256_loadu_ps, _mm256_max_ps, _mm256_min_ps, _mm256_movemask_ps, _mm256_mul_ps,
        _mm256_or_ps, _mm256_set1_ps, _mm256_sub_ps,
    };

    use glam::Vec3A;
    use obvhs::cwbvh::node::CwBvhNode;
    use obvhs::ray::Ray;
    use obvhs::triangle::Triangle;

    use super::{Bvh, Origins, bits};

    /// obvhs's box-entry clamp (`cwbvh::node::EPSILON`, private there): every child interval
    /// starts at `t ≥ 1e-4` in the BVH's units.
    const BOX_EPSILON: f32 = 0.0001;

    /// The eight lanes of group `g` of a bundle coordinate.
    #[inline(always)]
    fn lanes(v: &[f32; super::BUNDLE], g: usize) -> __m256 {
        // SAFETY: `g < 8`, so the eight floats from `8g` are inside the 64-float array; the
        // caller is compiled with AVX.
        unsafe { _mm256_loadu_ps(v.as_ptr().add(8 * g)) }
    }

    /// The rays of `active` that hit anything (see `Bvh::occluded_bundle`).
    #[target_feature(enable = "avx2")]
    pub(super) fn traverse(
        bvh: &Bvh,
        o: &Origins,
        dir: Vec3A,
        active: u64,
        stack: &mut Vec<(u32, u64)>,
    ) -> u64 {
        // The shared direction as `Ray::new_inf` stores it.
        let ray = Ray::new_inf(Vec3A::ZERO, dir);
        let inv = ray.inv_direction;
        let neg = [dir.x < 0.0, dir.y < 0.0, dir.z < 0.0];
        // obvhs visits the inner children by descending `slot ^ oct` (`ray_get_octant_inv4`).
        let oct = (if neg[0] { 0 } else { 4 })
            | (if neg[1] { 0 } else { 2 })
            | (if neg[2] { 0 } else { 1 });
        let mut blocked = 0u64;
        stack.clear();
        stack.push((0, active));
        while let Some((index, mask)) = stack.pop() {
            let mask = mask & !blocked;
            if mask == 0 {
                continue;
            }
            let node = &bvh.cw.nodes[index as usize];
            let hits = child_hits(node, o, inv, neg, mask);
            // Leaves first (as obvhs does), then the inner children nearest-last onto the stack.
            for slot in 0..8 {
                if hits[slot] != 0 && node.is_leaf(slot) {
                    let (first, count) = node.child_primitives(slot);
                    for prim in first..first + count {
                        let m = hits[slot] & !blocked;
                        if m == 0 {
                            break;
                        }
                        blocked |= triangle_hits(&bvh.tris[prim as usize], o, dir, m);
                    }
                }
            }
            if active & !blocked == 0 {
                break;
            }
            for key in 0..8 {
                let slot = key ^ oct;
                if hits[slot] != 0 && !node.is_leaf(slot) {
                    stack.push((node.child_node_index(slot), hits[slot]));
                }
            }
        }
        blocked
    }

    /// For each child slot of `node`, the rays of `mask` whose own slab test enters that
    /// child's box: `CwBvhNode::intersect_ray_simd`, lane for lane. Empty slots read 0.
    #[inline(always)]
    fn child_hits(
        node: &CwBvhNode,
        o: &Origins,
        inv: Vec3A,
        neg: [bool; 3],
        mask: u64,
    ) -> [u64; 8] {
        let adj = node.compute_extent() * inv;
        let mut occupied = 0u32;
        // Per child and axis: the quantised near and far planes times the scaled inverse
        // direction (`x_min * adj_ray_dir_inv_x` there).
        let mut near = [[0.0f32; 8]; 3];
        let mut far = [[0.0f32; 8]; 3];
        let axes = [
            (&node.child_min_x, &node.child_max_x, adj.x),
            (&node.child_min_y, &node.child_max_y, adj.y),
            (&node.child_min_z, &node.child_max_z, adj.z),
        ];
        for c in 0..8 {
            occupied |= ((node.child_meta[c] != 0) as u32) << c;
            for (a, &(lo, hi, s)) in axes.iter().enumerate() {
                let (n, f) = if neg[a] {
                    (hi[c], lo[c])
                } else {
                    (lo[c], hi[c])
                };
                near[a][c] = n as f32 * s;
                far[a][c] = f as f32 * s;
            }
        }
        let p = Vec3A::from(node.p);
        let mut hits = [0u64; 8];
        // SAFETY: this is inlined into `traverse`, compiled with AVX2.
        unsafe {
            let eps = _mm256_set1_ps(BOX_EPSILON);
            let tmax_ray = _mm256_set1_ps(f32::INFINITY);
            let (px, py, pz) = (
                _mm256_set1_ps(p.x),
                _mm256_set1_ps(p.y),
                _mm256_set1_ps(p.z),
            );
            let (ix, iy, iz) = (
                _mm256_set1_ps(inv.x),
                _mm256_set1_ps(inv.y),
                _mm256_set1_ps(inv.z),
            );
            for g in 0..8 {
                let lanes_on = (mask >> (8 * g)) as u32 & 0xff;
                if lanes_on == 0 {
                    continue;
                }
                // `(p - origin) * inv_direction`.
                let ox = _mm256_mul_ps(_mm256_sub_ps(px, lanes(&o.x, g)), ix);
                let oy = _mm256_mul_ps(_mm256_sub_ps(py, lanes(&o.y, g)), iy);
                let oz = _mm256_mul_ps(_mm256_sub_ps(pz, lanes(&o.z, g)), iz);
                for c in bits(occupied as u64) {
                    let t = |v: f32, off: __m256| _mm256_add_ps(_mm256_set1_ps(v), off);
                    let tmin = _mm256_max_ps(
                        t(near[0][c], ox),
                        _mm256_max_ps(t(near[1][c], oy), t(near[2][c], oz)),
                    );
                    let tmax = _mm256_min_ps(
                        t(far[0][c], ox),
                        _mm256_min_ps(t(far[1][c], oy), t(far[2][c], oz)),
                    );
                    let tmin = _mm256_max_ps(tmin, eps);
                    let tmax = _mm256_min_ps(tmax, tmax_ray);
                    let m = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(tmin, tmax)) as u32;
                    hits[c] |= ((m & lanes_on) as u64) << (8 * g);
                }
            }
        }
        hits
    }

    /// The rays of `mask` that hit `tri`: `Triangle::intersect` (Möller–Trumbore) with
    /// `t ∈ [0, ∞]`, lane for lane, with the ray-independent edges, normal and `1/det` once.
    #[inline(always)]
    fn triangle_hits(tri: &Triangle, o: &Origins, dir: Vec3A, mask: u64) -> u64 {
        let e1 = tri.v0 - tri.v1;
        let e2 = tri.v2 - tri.v0;
        let n = e1.cross(e2);
        let inv_det = 1.0 / n.dot(dir);
        if inv_det == 0.0 {
            return 0;
        }
        let mut hit = 0u64;
        // SAFETY: this is inlined into `traverse`, compiled with AVX2.
        unsafe {
            let s = _mm256_set1_ps;
            let (mul, add, sub) = (_mm256_mul_ps, _mm256_add_ps, _mm256_sub_ps);
            let (dx, dy, dz) = (s(dir.x), s(dir.y), s(dir.z));
            // `a · b` as glam's `Vec3A::dot` rounds it: `(ax bx + ay by) + az bz`.
            let dot = |ax: __m256, ay: __m256, az: __m256, b: Vec3A| {
                add(add(mul(ax, s(b.x)), mul(ay, s(b.y))), mul(az, s(b.z)))
            };
            let inv = s(inv_det);
            for g in 0..8 {
                let lanes_on = (mask >> (8 * g)) as u32 & 0xff;
                if lanes_on == 0 {
                    continue;
                }
                // c = v0 - origin; r = dir × c as glam's `Vec3A::cross` rounds it.
                let cx = sub(s(tri.v0.x), lanes(&o.x, g));
                let cy = sub(s(tri.v0.y), lanes(&o.y, g));
                let cz = sub(s(tri.v0.z), lanes(&o.z, g));
                let rx = sub(mul(dy, cz), mul(cy, dz));
                let ry = sub(mul(dz, cx), mul(cz, dx));
                let rz = sub(mul(dx, cy), mul(cx, dy));
                let u = mul(dot(rx, ry, rz, e2), inv);
                let v = mul(dot(rx, ry, rz, e1), inv);
                let w = sub(sub(s(1.0), u), v);
                let t = mul(dot(cx, cy, cz, n), inv);
                // Inside: no sign bit in u, v or w (so `-0.0` is outside, as there).
                let signs = _mm256_and_ps(_mm256_or_ps(_mm256_or_ps(u, v), w), s(-0.0));
                let outside = _mm256_movemask_ps(signs) as u32;
                if outside & lanes_on == lanes_on {
                    continue;
                }
                // `t >= tmin (0) && t <= tmax (∞)`.
                let in_range = _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(t, s(0.0)),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(t, s(f32::INFINITY)),
                );
                let m = _mm256_movemask_ps(in_range) as u32 & !outside & lanes_on;
                hit |= (m as u64) << (8 * g);
            }
        }
        hit
    }
}

/// The mask of the `n` lowest bits.
#[inline]
pub(crate) fn mask_below(n: usize) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

/// The indices of the set bits of `m`, lowest first.
#[inline]
pub(crate) fn bits(mut m: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (m != 0).then(|| {
            let i = m.trailing_zeros() as usize;
            m &= m - 1;
            i
        })
    })
}

#[cfg(test)]
mod tests {
    use glam::{Mat4, Vec3, Vec3A};

    use super::{BUNDLE, BundleScratch, bits};
    use crate::material::Material;
    use crate::scene::{MeshData, Scene};
    use crate::trace::{Bvh, Rng};

    /// A soup of small random triangles in the unit cube: many edges for rays to graze.
    fn soup(count: usize) -> Scene {
        let mut rng = Rng::new(7, 11);
        let mut u = || rng.next_f32();
        let mut positions = Vec::new();
        for _ in 0..count {
            let c = Vec3::new(u(), u(), u());
            for _ in 0..3 {
                positions.push(c + 0.1 * Vec3::new(u() - 0.5, u() - 0.5, u() - 0.5));
            }
        }
        let mut scene = Scene::new();
        let m = scene.add_material(Material::lambert([0.5; 3]));
        let mesh = MeshData {
            name: "soup",
            positions: &positions,
            normals: None,
            uvs: None,
            indices: None,
            material: m,
        };
        scene.add_mesh(&mesh, Mat4::IDENTITY).expect("finite soup");
        scene
    }

    #[test]
    fn every_bundled_ray_answers_as_the_single_ray_traversal() {
        let bvh = Bvh::new(&soup(3000));
        let mut rng = Rng::new(3, 5);
        let mut u = || rng.next_f32();
        let mut scratch = BundleScratch::default();
        let (mut rays, mut blocked) = (0u64, 0u64);
        for bundle in 0..400 {
            // Origins in a small cell (a packet's patch), some bundles reaching outside the soup.
            let centre = Vec3A::new(u(), u(), u()) * 1.4 - 0.2;
            let origins: Vec<Vec3A> = (0..BUNDLE - bundle % 7)
                .map(|_| centre + 0.05 * Vec3A::new(u() - 0.5, u() - 0.5, u() - 0.5))
                .collect();
            let o = bvh.bundle_origins(&origins);
            for k in 0..16 {
                // Random directions, and axis-aligned ones (the inverse direction's clamp).
                let d = if k < 3 {
                    let mut a = [0.0; 3];
                    a[k] = if u() < 0.5 { -1.0 } else { 1.0 };
                    Vec3A::from(a)
                } else {
                    Vec3A::new(u() - 0.5, u() - 0.5, u() - 0.5).normalize()
                };
                let active = (0..64).fold(0u64, |m, r| m | ((u() < 0.7) as u64) << r);
                let got = bvh.occluded_bundle(&o, d, active, &mut scratch);
                let mut want = 0u64;
                for r in bits(active & super::mask_below(origins.len())) {
                    want |= (bvh.occluded(origins[r], d) as u64) << r;
                }
                assert_eq!(got, want, "bundle {bundle}, direction {d}");
                rays += (active & super::mask_below(origins.len())).count_ones() as u64;
                blocked += want.count_ones() as u64;
            }
        }
        // Both outcomes are well represented.
        assert!(
            blocked > rays / 5 && blocked < rays * 4 / 5,
            "{blocked} of {rays}"
        );
    }

    /// Rays aimed exactly at triangle edges, where a barycentric coordinate is zero up to
    /// rounding: any difference in how it is rounded flips about half of the answers.
    #[test]
    fn rays_aimed_at_edges_answer_as_the_single_ray_traversal() {
        let scene = soup(40);
        let bvh = Bvh::new(&scene);
        let tris = scene.triangles();
        let mut rng = Rng::new(13, 17);
        let mut u = || rng.next_f32();
        let mut scratch = BundleScratch::default();
        let (mut rays, mut blocked) = (0u64, 0u64);
        for k in 0..20_000 {
            let t = tris[k % tris.len()];
            let lambda = u();
            let (a, b) = match k % 3 {
                0 => (t[0], t[1]),
                1 => (t[1], t[2]),
                _ => (t[2], t[0]),
            };
            let target = Vec3A::from(a + (b - a) * lambda);
            let origins: Vec<Vec3A> = (0..8)
                .map(|_| Vec3A::new(u(), u(), u()) * 3.0 - 1.0)
                .collect();
            let d = (target - origins[0]).normalize();
            let got = bvh.occluded_bundle(&bvh.bundle_origins(&origins), d, 0xff, &mut scratch);
            let mut want = 0u64;
            for (r, &o) in origins.iter().enumerate() {
                want |= (bvh.occluded(o, d) as u64) << r;
            }
            assert_eq!(got, want, "ray {k} towards {target} along {d}");
            rays += 1;
            blocked += want & 1;
        }
        assert!(
            blocked > rays / 5 && blocked < rays * 4 / 5,
            "{blocked} of {rays}"
        );
    }
}
