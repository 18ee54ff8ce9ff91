//! The bundled visibility against the ray-by-ray path it replaced, on real scenes.

use std::path::Path;

use super::{Baker, Local};
use crate::settings::{BakeSettings, Bounces, Toggle};
use crate::{Scene, default_scene, load_scene};

impl Baker {
    /// A pixel's row with every visibility ray traced alone through [`crate::trace::Bvh::blocked`],
    /// as `rows` did before direction bundles.
    fn row_ray_by_ray(&self, px: usize, row: &mut [f32]) {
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
                self.indirect(px, k, s, row, &mut local);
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
/// and ray by ray: they must agree to the bit.
fn assert_rows_match(name: &str, settings: &BakeSettings) {
    let baker = Baker::new(&scene(name), settings).expect("bakeable");
    let l = baker.cubemap().lights();
    let pixels: Vec<u32> = (0..settings.width * settings.height).collect();
    let mut bundled = vec![0.0f32; pixels.len() * l];
    baker.rows(&pixels, &mut bundled).expect("valid pixels");
    let mut reference = vec![0.0f32; l];
    let mut differing = 0;
    for (px, row) in bundled.chunks(l).enumerate() {
        baker.row_ray_by_ray(px, &mut reference);
        differing += row
            .iter()
            .zip(&reference)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
    }
    let rays = baker.effect_report()[0].rays;
    println!("{name}: {rays} bundled shadow rays, {differing} differing row entries");
    assert!(baker.plan().shadows.on, "{name}: shadows must be traced");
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
