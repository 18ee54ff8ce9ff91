//! The direct term's visibility rays as data, so that a benchmark can trace exactly the rays
//! `Baker::rows` traces through another ray tracer, and through the baker's own bundles.

use glam::Vec3A;

use super::Baker;
use super::direct::above_horizons;
use crate::error::BakeError;
use crate::trace::{BUNDLE, BundleScratch};

/// Visibility rays grouped as `Baker::rows` groups them: each bundle is up to 64 world-space
/// origins (surface points already offset), and for each light direction a mask of the origins
/// that trace it. Every ray is `origin + t·dir`, `t ∈ [0, ∞)`, an any-hit query.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RaySet {
    /// The light sample directions (unit), shared by every bundle.
    pub dirs: Vec<[f32; 3]>,
    /// The bundles.
    pub bundles: Vec<RayBundle>,
}

/// One bundle of a [`RaySet`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RayBundle {
    /// Ray origins (at most 64).
    pub origins: Vec<[f32; 3]>,
    /// Per direction of [`RaySet::dirs`], bit `r` set where origin `r` traces it.
    pub masks: Vec<u64>,
}

impl RaySet {
    /// Number of rays.
    pub fn rays(&self) -> u64 {
        self.bundles
            .iter()
            .flat_map(|b| &b.masks)
            .map(|m| m.count_ones() as u64)
            .sum()
    }
}

impl Baker {
    /// The visibility rays the direct term of `pixels` traces (with shadows on), bundled as
    /// [`Baker::rows`] bundles them.
    pub fn visibility_rays(&self, pixels: &[u32]) -> Result<RaySet, BakeError> {
        self.check(pixels, pixels.len() * self.cube.lights())?;
        let order = self.packet_order(pixels);
        let mut set = RaySet {
            dirs: self.lights.dirs.iter().map(|d| d.to_array()).collect(),
            bundles: Vec::new(),
        };
        let mut origins = Vec::with_capacity(BUNDLE);
        for packet in order.chunks(self.pixels_per_gather()) {
            let samples = self.packet_samples(packet.iter().map(|&k| pixels[k]));
            for bundle in samples.chunks(BUNDLE) {
                let normals = self.bundle_origins(bundle.iter().map(|b| b.2), &mut origins);
                let normals = &normals[..origins.len()];
                set.bundles.push(RayBundle {
                    origins: origins.iter().map(|o| o.to_array()).collect(),
                    masks: self
                        .lights
                        .dirs
                        .iter()
                        .map(|&d| above_horizons(normals, d))
                        .collect(),
                });
            }
        }
        Ok(set)
    }

    /// Traces `set` on the calling thread through the direction bundles of [`Baker::rows`];
    /// returns, per bundle and direction, the mask of blocked rays.
    pub fn trace_ray_set(&self, set: &RaySet) -> Vec<Vec<u64>> {
        crate::simd_state::clean_upper_state();
        let dirs: Vec<Vec3A> = set.dirs.iter().map(|&d| Vec3A::from(d)).collect();
        let mut scratch = BundleScratch::default();
        set.bundles
            .iter()
            .map(|b| {
                let origins: Vec<Vec3A> =
                    b.origins.iter().take(BUNDLE).map(|&o| o.into()).collect();
                let origins = self.bvh.bundle_origins(&origins);
                b.masks
                    .iter()
                    .zip(&dirs)
                    .map(|(&m, &d)| {
                        if m == 0 {
                            0
                        } else {
                            self.bvh.occluded_bundle(&origins, d, m, &mut scratch)
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// Traces `set` on the calling thread ray by ray through obvhs's own single-ray
    /// traversal (the reference the bundles reproduce); the result as [`Baker::trace_ray_set`].
    pub fn trace_ray_set_single(&self, set: &RaySet) -> Vec<Vec<u64>> {
        crate::simd_state::clean_upper_state();
        let dirs: Vec<Vec3A> = set.dirs.iter().map(|&d| Vec3A::from(d)).collect();
        set.bundles
            .iter()
            .map(|b| {
                b.masks
                    .iter()
                    .zip(&dirs)
                    .map(|(&m, &d)| {
                        let mut blocked = 0u64;
                        for (r, &o) in b.origins.iter().enumerate().take(BUNDLE) {
                            if m >> r & 1 != 0 && self.bvh.occluded(o.into(), d) {
                                blocked |= 1 << r;
                            }
                        }
                        blocked
                    })
                    .collect()
            })
            .collect()
    }
}
