//! The baker: BVH, camera, G-buffer and effect plan, made once; transport rows `T(x, ·)`
//! traced on demand for any set of pixels, in parallel, counting rays and time per effect.
//!
//! # Transport (docs/design.md §4)
//!
//! For a camera sample hitting `x` with shading normal `n`:
//!
//! ```text
//! T(x, j) = Σ_k V(x, ω_jk) · t(x, v, ω_jk) · max(0, n·ω_jk) · Δω_jk
//! ```
//!
//! over the `S` stratified sub-texels `k` of texel `j` (exact sub-texel solid angles; `S = 1` is
//! the texel centre), with `t = f_r / a_x` from [`crate::material`]. A pixel's row is the
//! luminance-weighted mean of its camera samples' rows (`Σ_k lum(a_k)/lum(a_x) · T_k / hits`).
//!
//! # Interreflection estimator
//!
//! Each pixel traces `P` paths (`P = 16 / camera samples`, at least 1). A path leaves `x` in a
//! cosine-weighted direction (pdf `cos θ / π`), so through the Lambert lobe of `x` the weight is
//! `k_d(x)`; at each hit `y` it adds `β · lum(a_y) · T_direct(y, j)` with `T_direct` the direct
//! Lambert row of `y` (texel centres, visibility if shadows are on, lobes folded), then
//! continues with `β ← β · lum(a_y) · k_d(y)`. Paths that escape add nothing (the environment is
//! already in the direct term). This is an unbiased estimate of `bounces`-bounce diffuse
//! interreflection, except that the bounce albedo's colour is replaced by its luminance
//! (T is monochrome) and `x`'s own Phong lobe is not gathered through.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use cubemap::Cubemap;
use glam::Vec3A;
use rayon::prelude::*;

use crate::camera::{AUTO_FOV_DEG, Camera, CameraSpec};
use crate::error::BakeError;
use crate::gbuffer::{self, CameraSample, GBuffer, strata};
use crate::material::max_exponent;
use crate::plan::{self, CONVEXITY_BUDGET, EffectPlan, Evidence};
use crate::scene::Scene;
use crate::settings::{BakeSettings, Toggle};
use crate::trace::Bvh;

mod direct;
mod interreflection;
mod ray_set;
use interreflection::pilot_indirect;
pub use ray_set::{RayBundle, RaySet};

const INV_PI: f32 = 1.0 / std::f32::consts::PI;

/// What one effect cost, for `--json` (docs/design.md §9).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EffectReport {
    /// `"shadows"`, `"glossy"` or `"interreflection"`.
    pub name: String,
    /// Whether the effect was simulated.
    pub on: bool,
    /// The plan's reason.
    pub reason: String,
    /// Time spent on the effect so far: thread-seconds divided by the rayon pool's size
    /// (wall-clock seconds when all threads are busy).
    pub seconds: f64,
    /// Rays traced for the effect so far.
    pub rays: u64,
}

#[derive(Default)]
struct Counters {
    total_rays: AtomicU64,
    shadow_rays: AtomicU64,
    indirect_rays: AtomicU64,
    shadow_ns: AtomicU64,
    glossy_ns: AtomicU64,
    indirect_ns: AtomicU64,
    phong: AtomicU64,
}

#[derive(Default)]
struct Local {
    shadow_rays: u64,
    indirect_rays: u64,
    shadow_ns: u64,
    glossy_ns: u64,
    indirect_ns: u64,
    phong: u64,
}

impl Local {
    fn flush(&self, c: &Counters) {
        let add = |a: &AtomicU64, v: u64| {
            if v > 0 {
                a.fetch_add(v, Ordering::Relaxed);
            }
        };
        add(&c.total_rays, self.shadow_rays + self.indirect_rays);
        add(&c.shadow_rays, self.shadow_rays);
        add(&c.indirect_rays, self.indirect_rays);
        add(&c.shadow_ns, self.shadow_ns);
        add(&c.glossy_ns, self.glossy_ns);
        add(&c.indirect_ns, self.indirect_ns);
        add(&c.phong, self.phong);
    }
}

/// Light directions and solid angles, flattened `l × S` (sub-texel `k` of texel `j` at
/// `j·S + k`).
struct Lights {
    dirs: Vec<Vec3A>,
    omegas: Vec<f32>,
    centre_dirs: Vec<Vec3A>,
    centre_omegas: Vec<f32>,
    per_texel: usize,
}

impl Lights {
    fn new(cube: &Cubemap, texel_samples: u32) -> Self {
        let offsets = strata(texel_samples);
        let s = offsets.len();
        let gx = offsets
            .iter()
            .filter(|o| o.1 == offsets[0].1)
            .count()
            .max(1);
        let gy = s / gx;
        let (hw, hh) = (0.5 / gx as f64, 0.5 / gy as f64);
        let mut dirs = Vec::with_capacity(cube.lights() * s);
        let mut omegas = Vec::with_capacity(cube.lights() * s);
        for j in 0..cube.lights() {
            for &(a, b) in &offsets {
                let (a, b) = (a as f64, b as f64);
                dirs.push(cube.sample_direction(j, a, b).as_vec3().into());
                omegas.push(cube.sub_solid_angle(j, a - hw, a + hw, b - hh, b + hh) as f32);
            }
        }
        Self {
            dirs,
            omegas,
            centre_dirs: cube
                .directions()
                .iter()
                .map(|d| d.as_vec3().into())
                .collect(),
            centre_omegas: cube.solid_angles().iter().map(|&w| w as f32).collect(),
            per_texel: s,
        }
    }
}

/// Traces transport rows for one scene, view and settings.
pub struct Baker {
    scene: Scene,
    bvh: Bvh,
    camera: Camera,
    cube: Cubemap,
    lights: Lights,
    gbuffer: GBuffer,
    samples: Vec<Option<CameraSample>>,
    per_pixel: usize,
    plan: EffectPlan,
    s_max: f32,
    counters: Counters,
    camera_rays: u64,
    pilot_rays: u64,
    pilot_seconds: f64,
}

/// Largest cubemap resolution R accepted (6·R² lights, about 6.4·10⁹).
pub const MAX_CUBE: usize = 1 << 15;

/// Largest texel or camera sample count accepted.
pub const MAX_SAMPLES: u32 = 256;

/// Bytes of memory available to this process: `MemAvailable` of `/proc/meminfo`, or 16 GiB
/// where that cannot be read. Used to refuse bakes that cannot fit before any work starts.
pub fn available_memory() -> u128 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u128>().ok())
        })
        .map(|kb| kb * 1024)
        .unwrap_or(16 << 30)
}

/// Bytes a bake with these settings needs besides the rows the caller asks for: the
/// G-buffer and camera samples, the light tables, per-thread scratch (direct visibility, and
/// the interreflection's hits with their visibility, `interreflection::Gather`), and the scene
/// copy with its BVH.
pub fn memory_estimate(settings: &BakeSettings, triangles: usize) -> u128 {
    let px = settings.width as u128 * settings.height as u128;
    let c = settings.camera_samples.max(1) as u128;
    let l = 6 * settings.cube as u128 * settings.cube as u128;
    let s = settings.texel_samples.max(1) as u128;
    let threads = rayon::current_num_threads() as u128;
    let gbuffer = px * 25 + px * c * std::mem::size_of::<Option<CameraSample>>() as u128;
    let lights = l * 32 + l * s * 20 + l * 20 + threads * l * s * 8;
    let gather = threads * (l * 1024 + 8192 * 80);
    gbuffer + lights + gather + triangles as u128 * 320
}

impl Baker {
    /// Builds the BVH, camera, G-buffer and effect plan. Refuses settings out of range and
    /// sizes that cannot fit in memory, with the estimate in the error.
    pub fn new(scene: &Scene, settings: &BakeSettings) -> Result<Self, BakeError> {
        let bad = |m: String| Err(BakeError::InvalidSetting(m));
        if settings.width == 0 || settings.height == 0 {
            return bad(format!(
                "image size {}x{} must be at least 1x1",
                settings.width, settings.height
            ));
        }
        if settings.cube == 0 {
            return bad("cube resolution R must be at least 1".into());
        }
        for (name, v) in [
            ("texel samples", settings.texel_samples),
            ("camera samples", settings.camera_samples),
        ] {
            if v == 0 || v > MAX_SAMPLES {
                return bad(format!("{name} = {v} is outside 1..={MAX_SAMPLES}"));
            }
        }
        let needed = memory_estimate(settings, scene.triangle_count());
        let available = available_memory();
        let pixels = settings.width as u128 * settings.height as u128;
        if needed > available || pixels > u32::MAX as u128 || settings.cube > MAX_CUBE {
            return Err(BakeError::TooLarge {
                width: settings.width,
                height: settings.height,
                cube: settings.cube,
                needed_bytes: needed,
                available_bytes: available,
            });
        }
        let Some((lo, hi)) = scene.bounds() else {
            return Err(BakeError::NoTriangles {
                detail: match scene.skipped_summary() {
                    s if s.is_empty() => "none was added".to_string(),
                    s => s,
                },
            });
        };
        let spec = scene
            .camera()
            .copied()
            .unwrap_or_else(|| CameraSpec::frame(lo, hi, AUTO_FOV_DEG))
            .with_override(&settings.camera);
        let camera = Camera::new(spec, settings.width, settings.height)?;
        let bvh = Bvh::new(scene);
        let cube = Cubemap::new(settings.cube);
        let s_max = max_exponent(settings.cube);
        let (gbuffer, mut samples) = gbuffer::build(
            scene,
            &bvh,
            &camera,
            settings.width,
            settings.height,
            settings.camera_samples,
            s_max,
        );
        let per_pixel = settings.camera_samples as usize;

        let visible: Vec<&CameraSample> = samples.iter().flatten().collect();
        let convexity =
            (settings.shadows == Toggle::Auto || settings.bounces.is_auto()).then(|| {
                let mut tris: Vec<u32> = visible.iter().map(|s| s.surface.tri).collect();
                tris.sort_unstable();
                tris.dedup();
                plan::convexity(scene, &tris, camera.eye(), CONVEXITY_BUDGET)
            });
        let convex = matches!(
            convexity,
            Some(plan::Convexity::Convex { .. } | plan::Convexity::NothingVisible)
        );
        let glossy: Vec<f32> = visible
            .iter()
            .filter(|s| s.surface.shading.lobe_matters())
            .map(|s| s.surface.shading.s)
            .collect();
        let mut evidence = Evidence {
            convexity,
            visible_samples: visible.len(),
            glossy_samples: glossy.len(),
            specular_samples: visible
                .iter()
                .filter(|s| s.surface.shading.ks > 0.0)
                .count(),
            max_exponent: glossy.iter().copied().fold(0.0, f32::max),
            indirect_ratio: None,
            exponent_limit: s_max,
        };
        let t0 = Instant::now();
        let mut pilot_rays = 0;
        if settings.bounces.is_auto() && !convex {
            let (ratio, rays) = pilot_indirect(scene, &bvh, &visible, s_max);
            evidence.indirect_ratio = Some(ratio);
            pilot_rays = rays;
        }
        let pilot_seconds = t0.elapsed().as_secs_f64();
        let plan = plan::decide(
            settings.shadows,
            settings.glossy,
            settings.bounces,
            &evidence,
        );
        for s in samples.iter_mut().flatten() {
            s.lobe = plan.glossy.on
                && s.surface.shading.ks > 0.0
                && (settings.glossy == Toggle::On || s.surface.shading.lobe_matters());
        }
        let camera_rays = pixels as u64 * per_pixel as u64;
        let counters = Counters::default();
        counters
            .total_rays
            .store(camera_rays + pilot_rays, Ordering::Relaxed);
        Ok(Self {
            scene: scene.clone(),
            bvh,
            camera,
            lights: Lights::new(&cube, settings.texel_samples),
            cube,
            gbuffer,
            samples,
            per_pixel,
            plan,
            s_max,
            counters,
            camera_rays,
            pilot_rays,
            pilot_seconds,
        })
    }

    /// The per-pixel albedo, mask and normals.
    pub fn gbuffer(&self) -> &GBuffer {
        &self.gbuffer
    }

    /// The light domain.
    pub fn cubemap(&self) -> &Cubemap {
        &self.cube
    }

    /// The effect plan, decided before any transport ray.
    pub fn plan(&self) -> &EffectPlan {
        &self.plan
    }

    /// The camera actually used (scene camera or framing, with overrides applied).
    pub fn camera(&self) -> &CameraSpec {
        self.camera.spec()
    }

    /// Writes the row of pixel `pixels[k]` into `out[k·l..(k+1)·l]` (`l` = cube lights), in
    /// parallel over packets of neighbouring pixels (whose visibility rays are traced as
    /// direction bundles). Rows of pixels that miss the scene are zero. Safe to call from
    /// several threads at once.
    pub fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), BakeError> {
        self.check(pixels, out.len())?;
        let mut rows = self.packets(pixels, out);
        rows.par_chunks_mut(self.pixels_per_gather()).for_each_init(
            || direct::Scratch::new(self.lights.dirs.len()),
            |scratch, packet| self.packet_rows(packet, scratch),
        );
        Ok(())
    }

    fn check(&self, pixels: &[u32], out_len: usize) -> Result<(), BakeError> {
        let expected = pixels.len() * self.cube.lights();
        if out_len != expected {
            return Err(BakeError::OutputSize {
                expected,
                actual: out_len,
            });
        }
        let count = self.gbuffer.width as u64 * self.gbuffer.height as u64;
        if let Some(&pixel) = pixels.iter().find(|&&p| p as u64 >= count) {
            return Err(BakeError::PixelOutOfRange {
                pixel,
                width: self.gbuffer.width,
                height: self.gbuffer.height,
            });
        }
        Ok(())
    }

    /// Rays traced so far (camera, pilot and transport rays), for progress display.
    pub fn rays_traced(&self) -> u64 {
        self.counters.total_rays.load(Ordering::Relaxed)
    }

    /// Phong lobe evaluations so far (lights inside the lobe's cutoff, [`crate::material::Shading::lobe_cutoff`]).
    pub fn phong_evaluations(&self) -> u64 {
        self.counters.phong.load(Ordering::Relaxed)
    }

    /// Camera rays traced for the G-buffer.
    pub fn camera_rays(&self) -> u64 {
        self.camera_rays
    }

    /// Seconds and rays per effect so far.
    pub fn effect_report(&self) -> Vec<EffectReport> {
        let threads = rayon::current_num_threads().max(1) as f64;
        let secs = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64 * 1e-9 / threads;
        let c = &self.counters;
        let p = &self.plan;
        vec![
            EffectReport {
                name: "shadows".into(),
                on: p.shadows.on,
                reason: p.shadows.reason.clone(),
                seconds: secs(&c.shadow_ns),
                rays: c.shadow_rays.load(Ordering::Relaxed),
            },
            EffectReport {
                name: "glossy".into(),
                on: p.glossy.on,
                reason: p.glossy.reason.clone(),
                seconds: secs(&c.glossy_ns),
                rays: 0,
            },
            EffectReport {
                name: "interreflection".into(),
                on: p.interreflection.on,
                reason: p.interreflection.reason.clone(),
                seconds: secs(&c.indirect_ns) + self.pilot_seconds,
                rays: c.indirect_rays.load(Ordering::Relaxed) + self.pilot_rays,
            },
        ]
    }

    /// Benchmark reference: traces exactly the visibility rays of the direct term of `pixels`
    /// (same origins, offsets and directions as [`Baker::rows`]) through the bare obvhs
    /// occlusion query, with no shading, in parallel the same way. Returns `(rays, occluded)`.
    pub fn occlusion_only(&self, pixels: &[u32]) -> Result<(u64, u64), BakeError> {
        self.check(pixels, pixels.len() * self.cube.lights())?;
        let (rays, hits) = pixels
            .par_iter()
            .map(|&px| {
                let px = px as usize;
                let mut rays = 0u64;
                let mut hits = 0u64;
                for s in self.samples[px * self.per_pixel..(px + 1) * self.per_pixel]
                    .iter()
                    .flatten()
                {
                    let x = &s.surface;
                    for &d in &self.lights.dirs {
                        if x.n.dot(d) > 0.0 {
                            rays += 1;
                            hits += self.bvh.blocked(x.p, x.ng, d) as u64;
                        }
                    }
                }
                (rays, hits)
            })
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        Ok((rays, hits))
    }
}

#[cfg(test)]
mod tests;
