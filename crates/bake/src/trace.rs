//! Ray queries on an obvhs CWBVH: any-hit occlusion for visibility, closest hit for camera
//! and bounce rays, and the scale-aware ray offset.

use glam::{Vec3, Vec3A};
use obvhs::{
    BvhBuildParams,
    bvh2::reinsertion::ReinsertionOptimizer,
    cwbvh::{CwBvh, bvh2_to_cwbvh::bvh2_to_cwbvh},
    ploc::PlocBuilder,
    ray::{Ray, RayHit},
    triangle::Triangle,
};

use crate::scene::Scene;

mod bundle;
pub(crate) use bundle::{BUNDLE, BundleScratch};

/// A CWBVH over the scene's triangles, with the triangles stored in BVH order so the
/// occlusion loop needs no index indirection.
pub(crate) struct Bvh {
    cw: CwBvh,
    tris: Vec<Triangle>,
    /// Relative part of the ray offset: `offset = eps_rel · (|p|∞ + extent)`.
    eps_rel: f32,
    extent: f32,
    /// The BVH holds the scene scaled by `unit`, the power of two (so the scaling is exact) that
    /// maps the scene's extent to about 2²⁰: obvhs's CWBVH traversal clamps every box entry to an
    /// absolute `t ≥ 1e-4`, which drops occluders closer than 10⁻⁴ units — every occluder of a
    /// millimetre-sized scene, and contact shadows in a metre-sized one. Scaled, the cut-off is
    /// about 10⁻¹⁰ of the extent at every scale.
    unit: f32,
    /// Whether the CPU has AVX2, which the direction bundles trace with.
    avx2: bool,
}

/// Relative ray offset: a few hundred f32 ulps of the coordinates' magnitude.
const EPS_REL: f32 = 3e-5;

/// A closest hit.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hit {
    /// Index of the triangle in the scene.
    pub(crate) tri: usize,
    /// Ray parameter of the hit.
    pub(crate) t: f32,
}

impl Bvh {
    /// Builds the BVH (obvhs PLOC + reinsertion + CWBVH conversion, the `medium_build`
    /// preset, without the debug-only validation pass of `build_cwbvh_from_tris`).
    pub(crate) fn new(scene: &Scene) -> Self {
        let (lo, hi) = scene
            .bounds()
            .unwrap_or((glam::Vec3::ZERO, glam::Vec3::ONE));
        let extent = (hi - lo).max_element();
        let unit = if extent > 0.0 && extent.is_finite() {
            2f32.powi((20 - extent.log2().ceil() as i32).clamp(-100, 100))
        } else {
            1.0
        };
        let to_unit = |p: glam::Vec3| Vec3A::from(p) * unit;
        let tris: Vec<Triangle> = scene
            .positions
            .iter()
            .map(|p| Triangle {
                v0: to_unit(p[0]),
                v1: to_unit(p[1]),
                v2: to_unit(p[2]),
            })
            .collect();
        let cfg = BvhBuildParams::medium_build();
        let mut bvh2 = PlocBuilder::with_capacity(tris.len()).build(
            cfg.ploc_search_distance,
            &tris,
            (0..tris.len() as u32).collect(),
            cfg.sort_precision,
            cfg.search_depth_threshold,
        );
        ReinsertionOptimizer::default().run(&mut bvh2, cfg.reinsertion_batch_ratio, None);
        let cw = bvh2_to_cwbvh(&bvh2, cfg.max_prims_per_leaf.clamp(1, 3), true, false);
        let ordered = cw
            .primitive_indices
            .iter()
            .map(|&i| tris[i as usize])
            .collect();
        Self {
            cw,
            tris: ordered,
            eps_rel: EPS_REL,
            extent: if extent > 0.0 { extent } else { 1.0 },
            unit,
            #[cfg(target_arch = "x86_64")]
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            avx2: false,
        }
    }

    /// Origin offset from surface point `p` along the geometric normal `ng`, to the side of
    /// direction `d`. Scale-aware: proportional to the magnitude of the coordinates and the
    /// scene's extent, so a 7 mm scene gets a 7 mm-sized epsilon.
    #[inline]
    pub(crate) fn offset(&self, p: Vec3A, ng: Vec3A, d: Vec3A) -> Vec3A {
        let eps = self.eps_rel * (p.abs().max_element() + 0.01 * self.extent);
        if ng.dot(d) >= 0.0 {
            p + ng * eps
        } else {
            p - ng * eps
        }
    }

    /// The origin of every visibility ray that [`Bvh::blocked`] traces from `p`: the offset to
    /// the side of `ng` (rays below the geometric plane are blocked without a trace).
    #[inline]
    pub(crate) fn lifted(&self, p: Vec3A, ng: Vec3A) -> Vec3A {
        self.offset(p, ng, ng)
    }

    /// Whether light from unit direction `d` is blocked at surface point `p` with geometric
    /// normal `ng` (facing the viewer): by the surface itself when `d` is below its plane (an
    /// interpolated shading normal can tilt above it near the terminator, and a ray sent there
    /// would leave through the wrong side), otherwise by any geometry along the offset ray.
    #[inline]
    pub(crate) fn blocked(&self, p: Vec3A, ng: Vec3A, d: Vec3A) -> bool {
        ng.dot(d) <= 0.0 || self.occluded(self.offset(p, ng, d), d)
    }

    /// Whether the ray from `origin` along unit `dir` hits anything (any hit, to infinity).
    #[inline]
    pub(crate) fn occluded(&self, origin: Vec3A, dir: Vec3A) -> bool {
        let ray = Ray::new_inf(origin * self.unit, dir);
        !self
            .cw
            .ray_traverse_miss(ray, |r, id| self.tris[id].intersect(r))
    }

    /// The closest hit along the ray, if any (`t` in world units).
    pub(crate) fn closest(&self, origin: Vec3A, dir: Vec3A) -> Option<Hit> {
        let ray = Ray::new_inf(origin * self.unit, dir);
        let mut hit = RayHit::none();
        if self
            .cw
            .ray_traverse(ray, &mut hit, |r, id| self.tris[id].intersect(r))
        {
            let tri = self.cw.primitive_indices[hit.primitive_id as usize] as usize;
            Some(Hit {
                tri,
                t: hit.t / self.unit,
            })
        } else {
            None
        }
    }
}

/// A small counter-based random number generator (PCG hash), so every pixel's samples are
/// reproducible whatever thread draws them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rng(u32);

impl Rng {
    /// A generator seeded by `(a, b)`.
    pub(crate) fn new(a: u32, b: u32) -> Self {
        Self(pcg(a ^ pcg(b.wrapping_add(0x9e37_79b9))))
    }

    /// A uniform number in [0, 1).
    pub(crate) fn next_f32(&mut self) -> f32 {
        self.0 = pcg(self.0);
        (self.0 >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }
}

fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Cosine-weighted direction about unit `n` from two uniform numbers (pdf `cos θ / π`).
pub(crate) fn cosine_sample(n: Vec3, u1: f32, u2: f32) -> Vec3 {
    let r = u1.sqrt();
    let phi = 2.0 * std::f32::consts::PI * u2;
    let (t, b) = n.any_orthonormal_pair();
    let z = (1.0 - u1).max(0.0).sqrt();
    (t * (r * phi.cos()) + b * (r * phi.sin()) + n * z).normalize()
}
