//! Scene builders and helpers shared by the integration tests.
#![allow(dead_code, reason = "each test binary uses a different subset")]

use bake::{BakeSettings, Baker, CameraOverride, Material, MeshData, Scene};
use glam::{Mat4, Vec3};

/// Adds the quad `corner, corner + a, corner + a + b, corner + b` (two triangles).
pub(crate) fn quad(scene: &mut Scene, corner: Vec3, a: Vec3, b: Vec3, material: u32) {
    let pos = [corner, corner + a, corner + a + b, corner + b];
    let idx = [0, 1, 2, 0, 2, 3];
    scene
        .add_mesh(
            &MeshData {
                name: "quad",
                positions: &pos,
                normals: None,
                uvs: None,
                indices: Some(&idx),
                material,
            },
            Mat4::IDENTITY,
        )
        .expect("a quad is a valid mesh");
}

/// A square ground plane `y = 0` of half-size `g` with the given material.
pub(crate) fn ground(scene: &mut Scene, g: f32, material: Material) {
    let m = scene.add_material(material);
    quad(
        scene,
        Vec3::new(-g, 0.0, -g),
        Vec3::new(0.0, 0.0, 2.0 * g),
        Vec3::new(2.0 * g, 0.0, 0.0),
        m,
    );
}

/// Settings for a camera at `eye` looking at `target`.
pub(crate) fn looking(
    eye: Vec3,
    target: Vec3,
    w: u32,
    h: u32,
    cube: usize,
    fov: f32,
) -> BakeSettings {
    BakeSettings {
        width: w,
        height: h,
        cube,
        camera: CameraOverride {
            eye: Some(eye),
            target: Some(target),
            up: Some(Vec3::Z),
            fov_deg: Some(fov),
        },
        ..BakeSettings::default()
    }
}

/// All rows of the image, row-major.
pub(crate) fn all_rows(baker: &Baker) -> Vec<f32> {
    let g = baker.gbuffer();
    let pixels: Vec<u32> = (0..g.width * g.height).collect();
    let mut out = vec![0.0; pixels.len() * baker.cubemap().lights()];
    baker.rows(&pixels, &mut out).expect("valid pixels");
    out
}

/// Reference quadrature `Σ_j f(ω_j) Δω_j` in f64 over the cubemap's texel centres.
pub(crate) fn quadrature(baker: &Baker, f: impl Fn(glam::DVec3) -> f64) -> f64 {
    let c = baker.cubemap();
    (0..c.lights())
        .map(|j| f(c.direction(j)) * c.solid_angle(j))
        .sum()
}
