//! Embree 3 (the `embree3` binding over Debian's `libembree-dev`) tracing a [`RaySet`]: the
//! anchor the bundles are measured against, on one thread.

use bake::RaySet;
use embree3::{
    BufferUsage, Device, Format, GeometryKind, IntersectContext, Ray, Ray8, Scene, ValidMask,
    ValidMaskN,
};
use glam::Vec3;

/// A committed Embree scene of the triangles (default build quality and flags).
pub(crate) struct Anchor {
    scene: Scene<'static>,
}

impl Anchor {
    /// Builds the scene of `tris`.
    pub(crate) fn new(tris: &[[Vec3; 3]]) -> anyhow::Result<Self> {
        let device = Device::new().map_err(|e| anyhow::anyhow!("embree device: {e:?}"))?;
        let mut mesh = device
            .create_geometry(GeometryKind::TRIANGLE)
            .map_err(|e| anyhow::anyhow!("embree geometry: {e:?}"))?;
        let n = tris.len();
        mesh.set_new_buffer::<[f32; 3]>(BufferUsage::VERTEX, 0, Format::FLOAT3, 12, 3 * n)
            .map_err(|e| anyhow::anyhow!("embree vertices: {e:?}"))?
            .copy_from_slice(
                &tris
                    .iter()
                    .flat_map(|t| t.map(|v| v.to_array()))
                    .collect::<Vec<_>>(),
            );
        mesh.set_new_buffer::<[u32; 3]>(BufferUsage::INDEX, 0, Format::UINT3, 12, n)
            .map_err(|e| anyhow::anyhow!("embree indices: {e:?}"))?
            .copy_from_slice(
                &(0..n as u32)
                    .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
                    .collect::<Vec<_>>(),
            );
        let mesh = mesh.commit();
        let mut scene = device
            .create_scene()
            .map_err(|e| anyhow::anyhow!("embree scene: {e:?}"))?;
        scene.attach_geometry(&mesh);
        scene.commit();
        Ok(Self { scene })
    }

    /// One `rtcOccluded1` per ray, in the set's order; per bundle and direction, the mask of
    /// blocked rays.
    pub(crate) fn trace1(&self, set: &RaySet) -> Vec<Vec<u64>> {
        let mut ctx = IntersectContext::coherent();
        set.bundles
            .iter()
            .map(|b| {
                b.masks
                    .iter()
                    .zip(&set.dirs)
                    .map(|(&m, &d)| {
                        let mut blocked = 0u64;
                        for (r, &o) in b.origins.iter().enumerate() {
                            if m >> r & 1 != 0 {
                                let mut ray = Ray::segment(o, d, 0.0, f32::INFINITY);
                                if self.scene.occluded(&mut ctx, &mut ray) {
                                    blocked |= 1 << r;
                                }
                            }
                        }
                        blocked
                    })
                    .collect()
            })
            .collect()
    }

    /// `rtcOccluded8` packets of the rays of one direction (8 neighbouring origins each, the
    /// coherent flag set); the result as [`Anchor::trace1`].
    pub(crate) fn trace8(&self, set: &RaySet) -> Vec<Vec<u64>> {
        let mut ctx = IntersectContext::coherent();
        set.bundles
            .iter()
            .map(|b| {
                b.masks
                    .iter()
                    .zip(&set.dirs)
                    .map(|(&m, &d)| {
                        let mut blocked = 0u64;
                        for (g, group) in b.origins.chunks(8).enumerate() {
                            let lanes = (m >> (8 * g)) & 0xff;
                            if lanes == 0 {
                                continue;
                            }
                            let mut origins = [[0.0f32; 3]; 8];
                            origins[..group.len()].copy_from_slice(group);
                            let mut ray = Ray8::new(origins, [d; 8]);
                            let mut valid = ValidMaskN::<8>::all_active();
                            for (i, v) in valid.lanes_mut().iter_mut().enumerate() {
                                if lanes >> i & 1 == 0 {
                                    *v = ValidMask::Invalid;
                                }
                            }
                            self.scene.occluded8(&mut ctx, &mut ray, &valid);
                            for i in 0..8 {
                                if lanes >> i & 1 != 0 && ray.tfar[i] == f32::NEG_INFINITY {
                                    blocked |= 1 << (8 * g + i);
                                }
                            }
                        }
                        blocked
                    })
                    .collect()
            })
            .collect()
    }
}
