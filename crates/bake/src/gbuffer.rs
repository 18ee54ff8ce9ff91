//! The G-buffer: what each camera sample sees (point, normals, shading), and the per-pixel
//! summary the renderer needs (albedo, mask, normal).

use glam::{Vec2, Vec3, Vec3A};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::material::{Shading, luminance};
use crate::scene::Scene;
use crate::trace::{Bvh, Hit};

/// The per-pixel data the renderer needs. For `mask == 0` pixels `albedo` is zero and
/// `normal` holds the world-space view direction of the pixel centre.
#[derive(Clone, Debug, PartialEq)]
pub struct GBuffer {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Linear albedo `a_x` (mean base colour of the pixel's camera samples that hit).
    pub albedo: Vec<[f32; 3]>,
    /// 1 where the pixel sees the scene (at least half its camera samples hit).
    pub mask: Vec<u8>,
    /// World unit shading normal facing the viewer (or the view direction where `mask == 0`).
    pub normal: Vec<[f32; 3]>,
}

/// A surface point seen by one camera sample or reached by a bounce.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Surface {
    /// Position.
    pub p: Vec3A,
    /// Unit shading normal, on the side the ray came from.
    pub n: Vec3A,
    /// Unit geometric normal, on the same side.
    pub ng: Vec3A,
    /// Mirror direction of the view direction about `n`.
    pub refl: Vec3A,
    /// Shading parameters (before the plan folds lobes).
    pub shading: Shading,
    /// Triangle index.
    pub tri: u32,
}

/// A camera sample that hit, with its weight in the pixel's row.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CameraSample {
    pub surface: Surface,
    /// `lum(a_k) / lum(a_x) / hits`: the sample's share of the pixel's monochrome row.
    pub weight: f32,
    /// Whether the Phong lobe is evaluated (set by the plan).
    pub lobe: bool,
}

/// Computes the surface at a hit of the ray `origin + t·dir`.
pub(crate) fn shade_hit(scene: &Scene, hit: Hit, origin: Vec3A, dir: Vec3A, s_max: f32) -> Surface {
    let tri = hit.tri;
    let p = origin + dir * hit.t;
    let v = scene.positions[tri].map(Vec3A::from);
    let (e1, e2, ep) = (v[1] - v[0], v[2] - v[0], p - v[0]);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (dp1, dp2) = (ep.dot(e1), ep.dot(e2));
    let den = d11 * d22 - d12 * d12;
    let (b1, b2) = if den > 0.0 {
        (
            ((d22 * dp1 - d12 * dp2) / den).clamp(0.0, 1.0),
            ((d11 * dp2 - d12 * dp1) / den).clamp(0.0, 1.0),
        )
    } else {
        (1.0 / 3.0, 1.0 / 3.0)
    };
    let b0 = (1.0 - b1 - b2).max(0.0);
    let mut ng = e1.cross(e2).normalize_or_zero();
    if ng.dot(dir) > 0.0 {
        ng = -ng;
    }
    let ns = scene.normals[tri];
    let mut n = (Vec3A::from(ns[0]) * b0 + Vec3A::from(ns[1]) * b1 + Vec3A::from(ns[2]) * b2)
        .normalize_or_zero();
    if n == Vec3A::ZERO || !n.is_finite() {
        n = ng;
    } else if n.dot(ng) < 0.0 {
        n = -n;
    }
    let uvs = scene.uvs[tri];
    let uv: Vec2 = uvs[0] * b0 + uvs[1] * b1 + uvs[2] * b2;
    let m = &scene.materials()[scene.material[tri] as usize];
    let textures = scene.textures();
    let mut base = m.base_color;
    if let Some(t) = m.base_color_texture.as_ref().and_then(|r| {
        textures
            .get(r.texture)
            .map(|tex| tex.sample(r.transform.apply(uv.to_array())))
    }) {
        base = [base[0] * t[0], base[1] * t[1], base[2] * t[2]];
    }
    let (mut metallic, mut roughness) = (m.metallic, m.roughness);
    if let Some(t) = m.metallic_roughness_texture.as_ref().and_then(|r| {
        textures
            .get(r.texture)
            .map(|tex| tex.sample(r.transform.apply(uv.to_array())))
    }) {
        roughness *= t[1];
        metallic *= t[2];
    }
    let view = -dir;
    let refl = 2.0 * n.dot(view) * n - view;
    Surface {
        p,
        n,
        ng,
        refl,
        shading: Shading::from_metal_rough(base, metallic, roughness, m.specular, s_max),
        tri: tri as u32,
    }
}

/// The stratified offsets `(dx, dy)` of `count` samples in a unit cell: a `gx × gy` grid of
/// cell centres with `gx · gy = count` and `gx` the largest divisor not above `√count`.
pub(crate) fn strata(count: u32) -> Vec<(f32, f32)> {
    let count = count.max(1);
    let mut gx = (count as f32).sqrt() as u32;
    while gx > 1 && !count.is_multiple_of(gx) {
        gx -= 1;
    }
    let gx = gx.max(1);
    let gy = count / gx;
    (0..count)
        .map(|k| {
            (
                ((k % gx) as f32 + 0.5) / gx as f32,
                ((k / gx) as f32 + 0.5) / gy as f32,
            )
        })
        .collect()
}

/// Traces the camera rays and returns the renderer's G-buffer and, per pixel, the camera
/// samples that hit (`camera_samples` slots per pixel, `None` for a miss).
pub(crate) fn build(
    scene: &Scene,
    bvh: &Bvh,
    camera: &Camera,
    width: u32,
    height: u32,
    camera_samples: u32,
    s_max: f32,
) -> (GBuffer, Vec<Option<CameraSample>>) {
    let c = camera_samples.max(1) as usize;
    let offsets = strata(camera_samples);
    let pixels = width as usize * height as usize;
    let mut samples: Vec<Option<CameraSample>> = vec![None; pixels * c];
    let mut albedo = vec![[0.0f32; 3]; pixels];
    let mut mask = vec![0u8; pixels];
    let mut normal = vec![[0.0f32; 3]; pixels];
    let eye = Vec3A::from(camera.eye());
    samples
        .par_chunks_mut(c)
        .zip(albedo.par_iter_mut())
        .zip(mask.par_iter_mut())
        .zip(normal.par_iter_mut())
        .enumerate()
        .for_each(|(px, (((slots, a), m), nrm))| {
            let (row, col) = ((px / width as usize) as u32, (px % width as usize) as u32);
            for (slot, &(dx, dy)) in slots.iter_mut().zip(&offsets) {
                let dir = Vec3A::from(camera.direction(row, col, dx, dy));
                *slot = bvh.closest(eye, dir).map(|hit| CameraSample {
                    surface: shade_hit(scene, hit, eye, dir, s_max),
                    weight: 0.0,
                    lobe: false,
                });
            }
            let hits: Vec<&mut CameraSample> = slots.iter_mut().flatten().collect();
            if hits.is_empty() || 2 * hits.len() < c {
                slots.iter_mut().for_each(|s| *s = None);
                *nrm = camera.direction(row, col, 0.5, 0.5).to_array();
                return;
            }
            let k = hits.len() as f32;
            let mut mean = [0.0f32; 3];
            let mut n = Vec3A::ZERO;
            for h in &hits {
                for (m, b) in mean.iter_mut().zip(h.surface.shading.albedo) {
                    *m += b / k;
                }
                n += h.surface.n;
            }
            let lum = luminance(mean);
            for h in hits {
                h.weight = if lum > 0.0 {
                    luminance(h.surface.shading.albedo) / lum / k
                } else {
                    1.0 / k
                };
            }
            *a = mean;
            *m = 1;
            *nrm = Vec3::from(n.normalize_or_zero()).to_array();
        });
    (
        GBuffer {
            width,
            height,
            albedo,
            mask,
            normal,
        },
        samples,
    )
}
