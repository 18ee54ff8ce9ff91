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

use glam::Vec3A;
use rayon::prelude::*;

use super::{Baker, INV_PI, Local};
use crate::gbuffer::{CameraSample, Surface, shade_hit};
use crate::material::luminance;
use crate::plan::INDIRECT_PATHS;
use crate::scene::Scene;
use crate::trace::{Bvh, Rng, cosine_sample};

impl Baker {
    pub(super) fn indirect(
        &self,
        px: usize,
        k: usize,
        s: &CameraSample,
        row: &mut [f32],
        local: &mut Local,
    ) {
        let paths = (INDIRECT_PATHS as usize / self.per_pixel).max(1);
        let x = &s.surface;
        let kd_x = if s.lobe {
            x.shading.kd
        } else {
            x.shading.folded().kd
        };
        let shadows = self.plan.shadows.on;
        let lights = &self.lights;
        for m in 0..paths {
            let mut rng = Rng::new(px as u32, (k * paths + m) as u32);
            let mut beta = kd_x * s.weight / paths as f32;
            let mut at: Surface = *x;
            for _ in 0..self.plan.bounces {
                let d: Vec3A = cosine_sample(at.n.into(), rng.next_f32(), rng.next_f32()).into();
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
                    for (j, r) in row.iter_mut().enumerate() {
                        let dj = lights.centre_dirs[j];
                        let c = y.n.dot(dj);
                        if c <= 0.0 {
                            continue;
                        }
                        if shadows {
                            local.indirect_rays += 1;
                            if self.bvh.blocked(y.p, y.ng, dj) {
                                continue;
                            }
                        }
                        *r += scale * c * lights.centre_omegas[j];
                    }
                }
                beta *= ysh.kd;
                at = y;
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
