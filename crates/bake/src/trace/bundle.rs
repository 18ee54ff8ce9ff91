//! Direction bundles: up to 64 occlusion rays that share one direction (a light sample's) from
//! nearby surface points, traced together through the CWBVH.
//!
//! A PRT bake traces every light direction from every visible point, so the rays of one
//! direction from one packet of neighbouring pixels are parallel and close, as in a shadow map.
//! The bundle walks the tree once for all of them: each node's quantised child boxes are decoded
//! and scaled by the shared inverse direction once, and only the origin-dependent part of the
//! slab test is done per ray. The rays that reach a child travel on as a 64-bit mask, and a ray
//! stops taking part as soon as it is blocked.
//!
//! **Exactness.** Every ray does the very node and triangle tests that obvhs's single-ray
//! traversal (`CwBvh::ray_traverse_miss`) does for it, with the same floating-point operations
//! in the same order, and "blocked" is an existence query (some leaf reached through passing
//! box tests holds a triangle that passes), which the visiting order cannot change. So each
//! ray's answer is bit for bit [`Bvh::occluded`]'s; `baker`'s tests check that on real scenes.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m128, _mm_add_ps, _mm_cmple_ps, _mm_max_ps, _mm_min_ps, _mm_movemask_ps, _mm_mul_ps,
    _mm_set_ps, _mm_set1_ps,
};

use glam::Vec3A;
use obvhs::ray::Ray;

use super::Bvh;

/// Largest number of rays in one bundle (the width of its masks).
pub(crate) const BUNDLE: usize = 64;

/// obvhs's box-entry clamp (`cwbvh::node::EPSILON`, private there): every child interval starts
/// at `t ≥ 1e-4` in the BVH's units.
#[cfg(target_arch = "x86_64")]
const BOX_EPSILON: f32 = 0.0001;

/// Per-thread state of bundle tracing: the traversal stack of `(node, rays)` entries.
#[derive(Default)]
pub(crate) struct BundleScratch {
    stack: Vec<(u32, u64)>,
    rays: Vec<Ray>,
}

impl Bvh {
    /// Bit `r` of the result is set where the ray from world-space `origins[r]` along unit `dir`
    /// hits anything, for the rays whose bit is set in `active` (the others read 0). Each bit is
    /// what [`Bvh::occluded`] answers for that ray.
    pub(crate) fn occluded_bundle(
        &self,
        origins: &[Vec3A],
        dir: Vec3A,
        active: u64,
        scratch: &mut BundleScratch,
    ) -> u64 {
        debug_assert!(origins.len() <= BUNDLE);
        let active = active & mask_below(origins.len());
        if active == 0 || self.cw.nodes.is_empty() {
            return 0;
        }
        scratch.rays.clear();
        scratch
            .rays
            .extend(origins.iter().map(|&o| Ray::new_inf(o * self.unit, dir)));
        #[cfg(target_arch = "x86_64")]
        {
            self.traverse_bundle(active, scratch)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            // obvhs's scalar node test is used off x86-64; trace ray by ray to match it exactly.
            let mut blocked = 0;
            for r in bits(active) {
                blocked |= (!self
                    .cw
                    .ray_traverse_miss(scratch.rays[r], |ray, id| self.tris[id].intersect(ray))
                    as u64)
                    << r;
            }
            blocked
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn traverse_bundle(&self, active: u64, scratch: &mut BundleScratch) -> u64 {
        let BundleScratch { stack, rays } = scratch;
        let dir = rays[0].direction;
        let inv = rays[0].inv_direction;
        let neg = [dir.x < 0.0, dir.y < 0.0, dir.z < 0.0];
        // The child order obvhs's traversal takes for this octant (`ray_get_octant_inv4`):
        // children are visited by descending `slot ^ oct`.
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
            let node = &self.cw.nodes[index as usize];
            let hits = child_hits(node, rays, inv, neg, mask);
            // Leaves first (as obvhs does), then the inner children nearest-last onto the stack.
            for slot in 0..8 {
                let m = hits[slot] & !blocked;
                if m == 0 || !node.is_leaf(slot) {
                    continue;
                }
                let (first, count) = node.child_primitives(slot);
                for prim in first..first + count {
                    let tri = &self.tris[prim as usize];
                    for r in bits(m & !blocked) {
                        if tri.intersect(&rays[r]) < f32::INFINITY {
                            blocked |= 1 << r;
                        }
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
}

/// For each child slot of `node`, the rays of `mask` whose own slab test (obvhs's
/// `CwBvhNode::intersect_ray_simd`, operation for operation) enters that child's box.
/// Empty slots read 0.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn child_hits(
    node: &obvhs::cwbvh::node::CwBvhNode,
    rays: &[Ray],
    inv: Vec3A,
    neg: [bool; 3],
    mask: u64,
) -> [u64; 8] {
    // SAFETY: SSE and SSE2 are part of the x86-64 baseline, so these intrinsics are always
    // available on this target.
    unsafe {
        let adj_inv = node.compute_extent() * inv;
        let q = |v: &[u8; 8], i: usize| {
            _mm_set_ps(
                v[i * 4 + 3] as f32,
                v[i * 4 + 2] as f32,
                v[i * 4 + 1] as f32,
                v[i * 4] as f32,
            )
        };
        // Shared by every ray: quantised near and far planes times the scaled inverse direction.
        let mut near = [[_mm_set1_ps(0.0); 3]; 2];
        let mut far = near;
        let axes = [
            (&node.child_min_x, &node.child_max_x, adj_inv.x),
            (&node.child_min_y, &node.child_max_y, adj_inv.y),
            (&node.child_min_z, &node.child_max_z, adj_inv.z),
        ];
        for i in 0..2 {
            for (a, &(lo, hi, s)) in axes.iter().enumerate() {
                let (n, f) = if neg[a] { (hi, lo) } else { (lo, hi) };
                let s = _mm_set1_ps(s);
                near[i][a] = _mm_mul_ps(q(n, i), s);
                far[i][a] = _mm_mul_ps(q(f, i), s);
            }
        }
        let p = Vec3A::from(node.p);
        let eps = _mm_set1_ps(BOX_EPSILON);
        let mut hits = [0u64; 8];
        for r in bits(mask) {
            let ray = &rays[r];
            let o = (p - ray.origin) * ray.inv_direction;
            let (ox, oy, oz) = (_mm_set1_ps(o.x), _mm_set1_ps(o.y), _mm_set1_ps(o.z));
            let tmax_ray = _mm_set1_ps(ray.tmax);
            let mut slots = 0u32;
            for i in 0..2 {
                let lane = |v: [__m128; 3]| {
                    [
                        _mm_add_ps(v[0], ox),
                        _mm_add_ps(v[1], oy),
                        _mm_add_ps(v[2], oz),
                    ]
                };
                let [nx, ny, nz] = lane(near[i]);
                let [fx, fy, fz] = lane(far[i]);
                let tmin = _mm_max_ps(_mm_max_ps(nx, _mm_max_ps(ny, nz)), eps);
                let tmax = _mm_min_ps(_mm_min_ps(fx, _mm_min_ps(fy, fz)), tmax_ray);
                slots |= (_mm_movemask_ps(_mm_cmple_ps(tmin, tmax)) as u32) << (4 * i);
            }
            slots &= occupied(node);
            for slot in bits(slots as u64) {
                hits[slot] |= 1 << r;
            }
        }
        hits
    }
}

/// Bit `s` set for each non-empty child slot `s`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn occupied(node: &obvhs::cwbvh::node::CwBvhNode) -> u32 {
    let mut m = 0;
    for (s, &meta) in node.child_meta.iter().enumerate() {
        m |= ((meta != 0) as u32) << s;
    }
    m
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
