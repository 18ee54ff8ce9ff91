//! The bundled visibility and gather against the ray-by-ray paths they replaced, on real
//! scenes.

use std::path::Path;

use glam::Vec3A;

use super::{Baker, INV_PI, Local};
use crate::gbuffer::{CameraSample, Surface, shade_hit};
use crate::material::luminance;
use crate::plan::INDIRECT_PATHS;
use crate::settings::{BakeSettings, Bounces, Toggle};
use crate::trace::{Rng, cosine_sample};
use crate::{Scene, default_scene, load_scene};

impl Baker {
    /// A pixel's row with every visibility and gather ray traced alone (shadow rays through
    /// [`crate::trace::Bvh::blocked`]), as `rows` did before direction bundles; returns the
    /// rays it counted.
    fn row_ray_by_ray(&self, px: usize, row: &mut [f32]) -> Local {
        row.fill(0.0);
        let mut local = Local::default();
        let slots = &self.samples[px * self.per_pixel..(px + 1) * self.per_pixel];
        for (k, s) in slots.iter().enumerate() {
            let Some(s) = s else { continue };
            let x = &s.surface;
            let dirs = &self.lights.dirs;
            self.direct(
                s,
                row,
                |i| !self.bvh.blocked(x.p, x.ng, dirs[i]),
                &mut local,
            );
            if self.plan.bounces > 0 {
                self.indirect_ray_by_ray(px, k, s, row, &mut local);
            }
        }
        local
    }

    /// Camera sample `k` of pixel `px`'s interreflection added to `row`, each path traced to
    /// its hits and each hit's shadow rays traced one by one as they are met.
    fn indirect_ray_by_ray(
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

fn scene(name: &str) -> Scene {
    if name == "default" {
        return default_scene();
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name);
    load_scene(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every row of the image, through `rows` (in one call, so pixels are packed into bundles)
/// and ray by ray: they must agree to the bit, and count the same shadow and bounce rays; rows
/// of a scattered subset must be the same bits too.
fn assert_rows_match(name: &str, settings: &BakeSettings) {
    let baker = Baker::new(&scene(name), settings).expect("bakeable");
    let l = baker.cubemap().lights();
    let pixels: Vec<u32> = (0..settings.width * settings.height).collect();
    let mut bundled = vec![0.0f32; pixels.len() * l];
    baker.rows(&pixels, &mut bundled).expect("valid pixels");
    let mut reference = vec![0.0f32; l];
    let mut differing = 0;
    let (mut shadow_rays, mut indirect_rays) = (0, 0);
    for (px, row) in bundled.chunks(l).enumerate() {
        let counted = baker.row_ray_by_ray(px, &mut reference);
        shadow_rays += counted.shadow_rays;
        indirect_rays += counted.indirect_rays;
        differing += row
            .iter()
            .zip(&reference)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
    }
    let report = baker.effect_report();
    // Scattered pixels, out of order: other packets and other shadow bundles, the same rows.
    let some: Vec<u32> = pixels.iter().rev().step_by(7).copied().collect();
    let mut scattered = vec![0.0f32; some.len() * l];
    baker.rows(&some, &mut scattered).expect("valid pixels");
    for (&px, row) in some.iter().zip(scattered.chunks(l)) {
        let whole = &bundled[px as usize * l..][..l];
        differing += row
            .iter()
            .zip(whole)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
    }
    let plan = baker.plan();
    println!(
        "{name}: {} bundled shadow rays, {} bounce rays, {differing} differing row entries",
        report[0].rays, report[2].rays
    );
    assert_eq!(plan.shadows.on, settings.shadows == Toggle::On, "{name}");
    if let Bounces::Fixed(n) = settings.bounces {
        assert_eq!(plan.bounces, n, "{name}: bounces");
        // No pilot estimate: the interreflection's rays are the rows' alone.
        assert_eq!(report[2].rays, indirect_rays, "{name}: bounce rays");
    }
    assert_eq!(report[0].rays, shadow_rays, "{name}: shadow rays");
    assert_eq!(differing, 0, "{name}: rows differ from the ray-by-ray path");
}

fn small(width: u32, cube: usize) -> BakeSettings {
    BakeSettings {
        width,
        height: width,
        cube,
        shadows: Toggle::On,
        ..BakeSettings::default()
    }
}

#[test]
fn bundled_rows_are_the_ray_by_ray_rows_on_real_scenes() {
    for name in [
        "default",
        "Suzanne/Suzanne.gltf",
        "TransmissionTest.glb",
        "CornellBox.glb",
    ] {
        assert_rows_match(name, &small(48, 8));
    }
}

#[test]
fn bundled_rows_match_with_camera_and_texel_samples_and_a_bounce() {
    let mut s = small(24, 6);
    s.camera_samples = 4;
    s.texel_samples = 4;
    s.bounces = Bounces::Fixed(1);
    assert_rows_match("CornellBox.glb", &s);
    // More camera samples than one bundle holds: a pixel spans several bundles.
    let mut s = small(8, 4);
    s.camera_samples = 100;
    assert_rows_match("default", &s);
}

#[test]
fn gathered_rows_are_the_ray_by_ray_rows_with_bounces_shadows_and_camera_samples() {
    for name in ["default", "Suzanne/Suzanne.gltf", "CornellBox.glb"] {
        for bounces in [1, 2] {
            for shadows in [Toggle::On, Toggle::Off] {
                for camera_samples in [1, 2, 5] {
                    let mut s = small(24, 6);
                    s.shadows = shadows;
                    s.bounces = Bounces::Fixed(bounces);
                    s.camera_samples = camera_samples;
                    assert_rows_match(name, &s);
                }
            }
        }
    }
}

#[test]
fn gathered_rows_match_with_texel_samples_and_a_pixel_over_several_bundles() {
    let mut s = small(16, 8);
    s.texel_samples = 4;
    s.bounces = Bounces::Fixed(2);
    assert_rows_match("TransmissionTest.glb", &s);
    // 100 camera samples: one path each, a pixel's samples over two direction bundles.
    let mut s = small(6, 4);
    s.camera_samples = 100;
    s.bounces = Bounces::Fixed(2);
    assert_rows_match("CornellBox.glb", &s);
}
