//! Interreflection: the path estimator behind `bounces ≥ 1`, and the pilot estimate the effect
//! plan uses to decide whether a scene calls for it.
//!
//! Each pixel traces `P` paths (`P = 16 / camera samples`, at least 1). A path leaves `x` in a
//! cosine-weighted direction (pdf `cos θ / π`), so through the Lambert lobe of `x` the weight is
//! `k_d(x)`; at each hit `y` it adds `β · lum(a_y) · T_direct(y, j)` with `T_direct` the direct
//! Lambert row of `y` (texel centres, visibility if shadows are on, lobes folded), then
//! continues with `β ← β · lum(a_y) · k_d(y)`. Paths that escape add nothing (the environment is
//! already in the direct term). This is an unbiased estimate of `bounces`-bounce diffuse
//! interreflection, except that the bounce albedo's colour is replaced by its luminance
//! (T is monochrome) and `x`'s own Phong lobe is not gathered through.
//!
//! **Gathering by bundles.** A path's directions do not depend on visibility, so the paths of
//! all camera samples of the pixels shaded together (`GATHER_PACKETS` packets, `baker/direct`)
//! are traced first ([`Gather`] keeps their hits); the hits are sorted along a Morton curve,
//! and for each light direction every run of [`BUNDLE`] neighbouring hits traces its shadow
//! rays together through `trace::bundle`, whose answers are [`crate::trace::Bvh::blocked`]'s
//! bit for bit. Each sample then adds its hits' rows, path by path, bounce by bounce and light
//! by light, as a ray-by-ray gather would, so the rows are the same bits.

use glam::Vec3A;
use rayon::prelude::*;

use super::direct::above_horizons;
use super::{Baker, INV_PI, Local};
use crate::gbuffer::{CameraSample, Surface, shade_hit};
use crate::material::luminance;
use crate::plan::INDIRECT_PATHS;
use crate::scene::Scene;
use crate::trace::{BUNDLE, BundleScratch, Bvh, Rng, cosine_sample};

/// A hit of a gather path that gathers light (its weight is positive).
#[derive(Clone, Copy, Debug)]
struct Bounce {
    p: Vec3A,
    n: Vec3A,
    ng: Vec3A,
    /// `β · lum(a_y) · k_d(y) / π`: the weight of the hit's direct Lambert row.
    scale: f32,
    /// Where its visibility lies in [`Gather::vis`]: shadow bundle `slot / 64`, ray `slot % 64`.
    slot: u32,
}

/// Per-thread buffers of the gather paths of the pixels shaded together. Their camera
/// samples have `h ≤ GATHER_PACKETS · 1024 · bounces ≤ 8192` hits that gather light (a packet
/// holds at most 64 samples of at most 16 paths each, or one pixel of up to 256 samples of one
/// path each); with `l` lights these buffers hold the hits (80 bytes each with their sort
/// keys, at most 640 KiB) and `⌈h / 64⌉ · l` visibility words, at most `1024 · l` bytes
/// (6 MiB at R = 32, the size of 256 rows).
#[derive(Default)]
pub(super) struct Gather {
    bounces: Vec<Bounce>,
    /// Per camera sample, in the order given, the end of its hits in `bounces`.
    ends: Vec<usize>,
    /// Morton key and index of each hit, sorted: neighbouring hits share a shadow bundle.
    order: Vec<(u64, u32)>,
    origins: Vec<Vec3A>,
    normals: Vec<(Vec3A, Vec3A)>,
    /// At `b · l + j`: bit `r` set where ray `r` of shadow bundle `b` sees light `j` (above both
    /// horizons and not blocked).
    vis: Vec<u64>,
    bundle: BundleScratch,
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread3(v: u32) -> u64 {
    let mut v = v as u64 & 0x1f_ffff;
    v = (v | v << 32) & 0x001f_0000_0000_ffff;
    v = (v | v << 16) & 0x001f_0000_ff00_00ff;
    v = (v | v << 8) & 0x100f_00f0_0f00_f00f;
    v = (v | v << 4) & 0x10c3_0c30_c30c_30c3;
    (v | v << 2) & 0x1249_2492_4924_9249
}

impl Baker {
    /// Traces the gather paths of camera samples given as `(pixel, slot, sample)` into `g`;
    /// with shadows on, also the visibility of every hit that gathers light, as direction
    /// bundles of neighbouring hits.
    pub(super) fn gather<'s>(
        &self,
        samples: impl Iterator<Item = (usize, usize, &'s CameraSample)>,
        g: &mut Gather,
        local: &mut Local,
    ) {
        g.bounces.clear();
        g.ends.clear();
        let paths = (INDIRECT_PATHS as usize / self.per_pixel).max(1);
        for (px, k, s) in samples {
            let x = &s.surface;
            let kd_x = if s.lobe {
                x.shading.kd
            } else {
                x.shading.folded().kd
            };
            for m in 0..paths {
                let mut rng = Rng::new(px as u32, (k * paths + m) as u32);
                let mut beta = kd_x * s.weight / paths as f32;
                let mut at: Surface = *x;
                for _ in 0..self.plan.bounces {
                    let d: Vec3A =
                        cosine_sample(at.n.into(), rng.next_f32(), rng.next_f32()).into();
                    if at.ng.dot(d) <= 0.0 || beta <= 0.0 {
                        break;
                    }
                    let origin = self.bvh.offset(at.p, at.ng, d);
                    local.indirect_rays += 1;
                    let Some(hit) = self.bvh.closest(origin, d) else {
                        break;
                    };
                    let y = shade_hit(&self.scene, hit, origin, d, self.s_max);
                    let ysh = y.shading.folded();
                    beta *= luminance(ysh.albedo);
                    let scale = beta * ysh.kd * INV_PI;
                    if scale > 0.0 {
                        g.bounces.push(Bounce {
                            p: y.p,
                            n: y.n,
                            ng: y.ng,
                            scale,
                            slot: 0,
                        });
                    }
                    beta *= ysh.kd;
                    at = y;
                }
            }
            g.ends.push(g.bounces.len());
        }
        if self.plan.shadows.on {
            self.gather_visibility(g);
        }
    }

    /// Fills `g.vis` and the hits' slots: the hits sorted along a Morton curve of their
    /// bounding box, then per run of [`BUNDLE`] and light direction, the rays that
    /// [`crate::trace::Bvh::blocked`] would trace (same origins, offsets and directions),
    /// traced together.
    fn gather_visibility(&self, g: &mut Gather) {
        let l = self.lights.centre_dirs.len();
        let (lo, hi) = g.bounces.iter().fold(
            (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY)),
            |(lo, hi), b| (lo.min(b.p), hi.max(b.p)),
        );
        let cells = ((1u32 << 21) - 1) as f32;
        let size = (hi - lo).max_element();
        let to_cell = if size > 0.0 { cells / size } else { 0.0 };
        g.order.clear();
        g.order.extend(g.bounces.iter().enumerate().map(|(i, b)| {
            let c = ((b.p - lo) * to_cell).min(Vec3A::splat(cells)).as_uvec3();
            (
                spread3(c.x) | spread3(c.y) << 1 | spread3(c.z) << 2,
                i as u32,
            )
        }));
        g.order.sort_unstable();
        // Every word of the first `len` is written below.
        let len = g.order.len().div_ceil(BUNDLE) * l;
        if g.vis.len() < len {
            g.vis.resize(len, 0);
        }
        let words = g.vis[..len].chunks_mut(l);
        for (c, (run, vis)) in g.order.chunks(BUNDLE).zip(words).enumerate() {
            g.origins.clear();
            g.normals.clear();
            for (r, &(_, i)) in run.iter().enumerate() {
                let b = &mut g.bounces[i as usize];
                b.slot = (c * BUNDLE + r) as u32;
                g.origins.push(self.bvh.lifted(b.p, b.ng));
                g.normals.push((b.n, b.ng));
            }
            let origins = self.bvh.bundle_origins(&g.origins);
            for (v, &d) in vis.iter_mut().zip(&self.lights.centre_dirs) {
                let up = above_horizons(&g.normals, d);
                *v = if up == 0 {
                    0
                } else {
                    up & !self.bvh.occluded_bundle(&origins, d, up, &mut g.bundle)
                };
            }
        }
    }

    /// Adds to `row` the light gathered by camera sample `r` of those whose paths `g` holds:
    /// its hits' direct Lambert rows, in path and bounce order, light by light.
    pub(super) fn indirect(&self, g: &Gather, r: usize, row: &mut [f32], local: &mut Local) {
        let start = if r == 0 { 0 } else { g.ends[r - 1] };
        let shadows = self.plan.shadows.on;
        let lights = &self.lights;
        let l = row.len();
        for b in &g.bounces[start..g.ends[r]] {
            let lane = b.slot as usize % BUNDLE;
            let vis = if shadows {
                &g.vis[b.slot as usize / BUNDLE * l..][..l]
            } else {
                &[]
            };
            for (j, r) in row.iter_mut().enumerate() {
                let c = b.n.dot(lights.centre_dirs[j]);
                if c <= 0.0 {
                    continue;
                }
                if shadows {
                    local.indirect_rays += 1;
                    if vis[j] >> lane & 1 == 0 {
                        continue;
                    }
                }
                *r += b.scale * c * lights.centre_omegas[j];
            }
        }
    }
}

/// Pilot estimate of indirect relative to direct light: from up to 256 visible samples,
/// 16 cosine-weighted rays each. With `h` the fraction of rays that hit geometry and `ā` the
/// mean diffuse reflectance `lum(a_y)·k_d(y)` of what they hit, one bounce adds about `h·ā`
/// of the light while the direct term keeps `1 − h`; the ratio is `mean(h·ā) / (1 − mean h)`.
/// It is an upper bound: it assumes the surfaces seen are as bright as the unoccluded sky.
pub(super) fn pilot_indirect(
    scene: &Scene,
    bvh: &Bvh,
    visible: &[&CameraSample],
    s_max: f32,
) -> (f64, u64) {
    const PIXELS: usize = 256;
    const RAYS: usize = 16;
    if visible.is_empty() {
        return (0.0, 0);
    }
    let stride = (visible.len() / PIXELS).max(1);
    let picks: Vec<&CameraSample> = visible.iter().step_by(stride).copied().collect();
    let per: Vec<(f64, f64)> = picks
        .par_iter()
        .enumerate()
        .map(|(i, s)| {
            let x = &s.surface;
            let mut rng = Rng::new(i as u32, 0xfeed);
            let (mut hits, mut refl) = (0.0, 0.0);
            for _ in 0..RAYS {
                let d: Vec3A = cosine_sample(x.n.into(), rng.next_f32(), rng.next_f32()).into();
                let origin = bvh.offset(x.p, x.ng, d);
                if let Some(hit) = bvh.closest(origin, d) {
                    let y = shade_hit(scene, hit, origin, d, s_max).shading.folded();
                    hits += 1.0;
                    refl += (luminance(y.albedo) * y.kd) as f64;
                }
            }
            (hits / RAYS as f64, refl / RAYS as f64)
        })
        .collect();
    let n = per.len() as f64;
    let h = per.iter().map(|p| p.0).sum::<f64>() / n;
    let ha = per.iter().map(|p| p.1).sum::<f64>() / n;
    (ha / (1.0 - h).max(0.05), (per.len() * RAYS) as u64)
}
