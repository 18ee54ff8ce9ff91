//! The direct term of the rows: visibility traced per light direction across a packet of
//! neighbouring pixels (direction bundles, `trace::bundle`), then the Lambert and Phong
//! shading of each camera sample.

use std::time::Instant;

use glam::Vec3A;

use super::interreflection::Gather;
use super::{Baker, INV_PI, Local};
use crate::gbuffer::CameraSample;
use crate::material::Shading;
use crate::trace::{BUNDLE, BundleScratch};

/// Per-thread buffers of a packet.
pub(super) struct Scratch {
    /// Per light sample `i`, bit `r`: sample `r` of the bundle sees light sample `i`.
    vis: Vec<u64>,
    origins: Vec<Vec3A>,
    bundle: BundleScratch,
    /// The interreflection's paths and their visibility.
    gather: Gather,
}

impl Scratch {
    pub(super) fn new(light_samples: usize) -> Self {
        Self {
            vis: vec![0; light_samples],
            origins: Vec::with_capacity(BUNDLE),
            bundle: BundleScratch::default(),
            gather: Gather::default(),
        }
    }
}

/// Packets of pixels shaded together: their gather paths' hits share shadow bundles, which are
/// more compact (fewer BVH nodes per ray) the more hits are sorted into them.
pub(super) const GATHER_PACKETS: usize = 4;

/// A pixel and its row, in a packet.
pub(super) type PixelRow<'a> = (u32, &'a mut [f32]);

/// Interleaves the bits of `x` and `y` (Morton order), so that consecutive keys are near
/// each other in the image.
fn morton(x: u32, y: u32) -> u64 {
    let spread = |v: u32| {
        let mut v = v as u64;
        v = (v | (v << 16)) & 0x0000_ffff_0000_ffff;
        v = (v | (v << 8)) & 0x00ff_00ff_00ff_00ff;
        v = (v | (v << 4)) & 0x0f0f_0f0f_0f0f_0f0f;
        v = (v | (v << 2)) & 0x3333_3333_3333_3333;
        (v | (v << 1)) & 0x5555_5555_5555_5555
    };
    spread(x) | (spread(y) << 1)
}

impl Baker {
    /// The pixels with their rows of `out`, in [`Baker::packet_order`].
    pub(super) fn packets<'a>(&self, pixels: &[u32], out: &'a mut [f32]) -> Vec<PixelRow<'a>> {
        let mut rows: Vec<Option<PixelRow<'a>>> = pixels
            .iter()
            .copied()
            .zip(out.chunks_mut(self.cube.lights()))
            .map(Some)
            .collect();
        self.packet_order(pixels)
            .into_iter()
            .filter_map(|k| rows[k].take())
            .collect()
    }

    /// Indices into `pixels` in Morton order of the image, so that each chunk of
    /// [`Baker::pixels_per_packet`] is a compact patch.
    pub(super) fn packet_order(&self, pixels: &[u32]) -> Vec<usize> {
        let width = self.gbuffer.width;
        let mut order: Vec<(u64, usize)> = pixels
            .iter()
            .enumerate()
            .map(|(k, &px)| (morton(px % width, px / width), k))
            .collect();
        order.sort_unstable();
        order.into_iter().map(|o| o.1).collect()
    }

    /// The camera samples that hit, of the pixels of a packet, in order, with the index of
    /// their pixel in the packet and their slot.
    pub(super) fn packet_samples(
        &self,
        pixels: impl Iterator<Item = u32>,
    ) -> Vec<(usize, usize, &CameraSample)> {
        let mut samples = Vec::new();
        for (q, px) in pixels.enumerate() {
            let px = px as usize;
            let slots = &self.samples[px * self.per_pixel..(px + 1) * self.per_pixel];
            for (k, s) in slots.iter().enumerate() {
                if let Some(s) = s {
                    samples.push((q, k, s));
                }
            }
        }
        samples
    }

    /// Pixels whose camera samples fill one direction bundle.
    pub(super) fn pixels_per_packet(&self) -> usize {
        (BUNDLE / self.per_pixel).max(1)
    }

    /// Pixels that [`Baker::rows`] shades together: [`GATHER_PACKETS`] packets, whose gather
    /// paths' hits share their shadow bundles.
    pub(super) fn pixels_per_gather(&self) -> usize {
        self.pixels_per_packet() * GATHER_PACKETS
    }

    /// The rows of [`GATHER_PACKETS`] packets: the gather paths of all their camera samples
    /// (with their visibility) first, then visibility bundle by bundle of at most [`BUNDLE`]
    /// samples, and each pixel's samples in order (direct, then indirect), as a pixel alone
    /// would be shaded.
    pub(super) fn packet_rows(&self, packet: &mut [PixelRow<'_>], scratch: &mut Scratch) {
        crate::simd_state::clean_upper_state();
        let mut local = Local::default();
        for (_, row) in packet.iter_mut() {
            row.fill(0.0);
        }
        let samples = self.packet_samples(packet.iter().map(|p| p.0));
        let shadows = self.plan.shadows.on;
        let bounces = self.plan.bounces > 0;
        if bounces {
            let t0 = Instant::now();
            let paths = samples
                .iter()
                .map(|&(q, k, s)| (packet[q].0 as usize, k, s));
            self.gather(paths, &mut scratch.gather, &mut local);
            local.indirect_ns += t0.elapsed().as_nanos() as u64;
        }
        for (b, bundle) in samples.chunks(BUNDLE).enumerate() {
            if shadows {
                let t0 = Instant::now();
                self.bundle_visibility(bundle.iter().map(|b| b.2), scratch);
                local.shadow_ns += t0.elapsed().as_nanos() as u64;
            }
            for (r, &(q, _, s)) in bundle.iter().enumerate() {
                let (_, row) = &mut packet[q];
                let vis = &scratch.vis;
                self.direct(s, row, |i| vis[i] >> r & 1 != 0, &mut local);
                if bounces {
                    let t0 = Instant::now();
                    self.indirect(&scratch.gather, b * BUNDLE + r, row, &mut local);
                    local.indirect_ns += t0.elapsed().as_nanos() as u64;
                }
            }
        }
        local.flush(&self.counters);
    }

    /// Fills `scratch.vis`: bit `r` of entry `i` is set where bundle sample `r` sees light
    /// sample `i` (above its shading and geometric horizons, and not blocked).
    fn bundle_visibility<'s>(
        &self,
        bundle: impl Iterator<Item = &'s CameraSample>,
        scratch: &mut Scratch,
    ) {
        let normals = self.bundle_origins(bundle, &mut scratch.origins);
        let normals = &normals[..scratch.origins.len()];
        let origins = self.bvh.bundle_origins(&scratch.origins);
        for (v, &d) in scratch.vis.iter_mut().zip(&self.lights.dirs) {
            let up = above_horizons(normals, d);
            *v = if up == 0 {
                0
            } else {
                up & !self
                    .bvh
                    .occluded_bundle(&origins, d, up, &mut scratch.bundle)
            };
        }
    }

    /// Writes the bundle's ray origins (world space) to `origins` and returns the samples'
    /// shading and geometric normals.
    pub(super) fn bundle_origins<'s>(
        &self,
        bundle: impl Iterator<Item = &'s CameraSample>,
        origins: &mut Vec<Vec3A>,
    ) -> [(Vec3A, Vec3A); BUNDLE] {
        let mut normals = [(Vec3A::ZERO, Vec3A::ZERO); BUNDLE];
        origins.clear();
        for (r, s) in bundle.take(BUNDLE).enumerate() {
            let x = &s.surface;
            normals[r] = (x.n, x.ng);
            origins.push(self.bvh.lifted(x.p, x.ng));
        }
        normals
    }

    /// Adds camera sample `s`'s direct term to `row`; `visible(i)` says whether light sample
    /// `i`, above the shading horizon, is unblocked (asked only when shadows are on).
    pub(super) fn direct(
        &self,
        s: &CameraSample,
        row: &mut [f32],
        visible: impl Fn(usize) -> bool,
        local: &mut Local,
    ) {
        let x = &s.surface;
        let lights = &self.lights;
        let shadows = self.plan.shadows.on;
        let per = lights.per_texel;
        let w = s.weight;
        let t0 = Instant::now();
        let mut rays = 0;
        if !s.lobe {
            // One fused pass: the Lambert term (its time counts as shadows).
            let kd = x.shading.folded().kd * INV_PI * w;
            for (j, r) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for i in j * per..(j + 1) * per {
                    let d = lights.dirs[i];
                    let c = x.n.dot(d);
                    if c > 0.0 {
                        if shadows {
                            rays += 1;
                            if !visible(i) {
                                continue;
                            }
                        }
                        acc += c * lights.omegas[i];
                    }
                }
                *r += kd * acc;
            }
            if shadows {
                local.shadow_rays += rays;
                local.shadow_ns += t0.elapsed().as_nanos() as u64;
            }
            return;
        }
        let sh = x.shading;
        let kd = sh.kd * INV_PI;
        let cut = Shading::lobe_cutoff(sh.s);
        for (j, r) in row.iter_mut().enumerate() {
            let mut acc = 0.0;
            for i in j * per..(j + 1) * per {
                let d = lights.dirs[i];
                if x.n.dot(d) <= 0.0 {
                    continue;
                }
                if shadows {
                    rays += 1;
                    if !visible(i) {
                        continue;
                    }
                }
                let cr = x.refl.dot(d);
                let lobe = if cr > cut {
                    local.phong += 1;
                    sh.ks * Shading::phong(sh.s, cr)
                } else {
                    0.0
                };
                let f = kd + lobe;
                acc += f * x.n.dot(d) * lights.omegas[i];
            }
            *r += w * acc;
        }
        local.shadow_rays += rays;
        local.glossy_ns += t0.elapsed().as_nanos() as u64;
    }
}

/// Bit `r` set where light direction `d` is above both horizons of sample `r`: the ones
/// [`crate::trace::Bvh::blocked`] traces.
#[inline]
pub(super) fn above_horizons(normals: &[(Vec3A, Vec3A)], d: Vec3A) -> u64 {
    let mut up = 0u64;
    for (r, &(n, ng)) in normals.iter().enumerate() {
        up |= ((n.dot(d) > 0.0 && ng.dot(d) > 0.0) as u64) << r;
    }
    up
}
