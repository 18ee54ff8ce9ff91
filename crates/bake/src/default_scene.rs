//! The built-in scene: a ground plane, a plant-like cluster of leaves that casts intricate
//! shadows (paper Fig. 1 / 7e), and a glossy copper sphere, with a camera that frames all three.

use glam::{Mat4, Quat, Vec3};

use crate::camera::CameraSpec;
use crate::material::Material;
use crate::scene::{MeshData, Scene};

/// Number of leaves on the plant.
pub const LEAVES: usize = 48;

/// The built-in default scene (needs no files).
pub fn default_scene() -> Scene {
    let mut scene = Scene::new();
    let ground = scene.add_material(Material {
        name: "ground".into(),
        ..Material::lambert([0.62, 0.6, 0.56])
    });
    let leaf = scene.add_material(Material {
        name: "leaf".into(),
        ..Material::lambert([0.22, 0.5, 0.16])
    });
    let stem = scene.add_material(Material {
        name: "stem".into(),
        ..Material::lambert([0.35, 0.25, 0.15])
    });
    let copper = scene.add_material(Material {
        name: "copper".into(),
        ..Material::metal_rough([0.95, 0.64, 0.54], 1.0, 0.35)
    });

    let g = 8.0;
    let plane = [
        Vec3::new(-g, 0.0, -g),
        Vec3::new(g, 0.0, -g),
        Vec3::new(g, 0.0, g),
        Vec3::new(-g, 0.0, g),
    ];
    add(
        &mut scene,
        "ground",
        &plane,
        None,
        &[0, 2, 1, 0, 3, 2],
        ground,
        Mat4::IDENTITY,
    );

    let base = Vec3::new(-1.1, 0.0, -0.2);
    let (pos, idx) = box_mesh(Vec3::new(0.03, 1.1, 0.03));
    let at = Mat4::from_translation(base + Vec3::new(0.0, 1.1, 0.0));
    add(&mut scene, "stem", &pos, None, &idx, stem, at);

    let (pos, nrm, idx) = leaf_mesh(1.0, 0.34, 10);
    for i in 0..LEAVES {
        let f = i as f32 / (LEAVES - 1) as f32;
        let height = 0.35 + 1.6 * f;
        let yaw = i as f32 * 137.507_77f32.to_radians();
        let pitch = (-5.0 - 30.0 * (1.0 - f)).to_radians();
        let scale = 1.0 - 0.5 * f;
        let m = Mat4::from_scale_rotation_translation(
            Vec3::splat(scale),
            Quat::from_rotation_y(yaw) * Quat::from_rotation_z(pitch),
            base + Vec3::new(0.0, height, 0.0),
        );
        add(&mut scene, "leaf", &pos, Some(&nrm), &idx, leaf, m);
    }

    let (pos, nrm, idx) = uv_sphere(48, 24);
    let m = Mat4::from_scale_rotation_translation(
        Vec3::splat(0.75),
        Quat::IDENTITY,
        Vec3::new(1.15, 0.75, 0.35),
    );
    add(&mut scene, "sphere", &pos, Some(&nrm), &idx, copper, m);

    scene.set_camera(Some(CameraSpec {
        eye: Vec3::new(0.3, 2.7, 6.2),
        target: Vec3::new(0.0, 0.85, 0.0),
        up: Vec3::Y,
        fov_deg: 38.0,
    }));
    scene
}

fn add(
    scene: &mut Scene,
    name: &str,
    positions: &[Vec3],
    normals: Option<&[Vec3]>,
    indices: &[u32],
    material: u32,
    transform: Mat4,
) {
    let mesh = MeshData {
        name,
        positions,
        normals,
        uvs: None,
        indices: Some(indices),
        material,
    };
    // The built-in meshes are finite, indexed in range and use existing materials.
    if let Err(e) = scene.add_mesh(&mesh, transform) {
        scene.warn(format!("default scene: {e}"));
    }
}

/// An axis-aligned box of half-extents `h` centred at the origin (flat-shaded).
fn box_mesh(h: Vec3) -> (Vec<Vec3>, Vec<u32>) {
    let mut pos = Vec::new();
    let mut idx = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let n = Vec3::from_array(std::array::from_fn(|k| if k == axis { sign } else { 0.0 }));
            let (u, v) = (
                Vec3::from_array(std::array::from_fn(|k| (k == (axis + 1) % 3) as u8 as f32)),
                Vec3::from_array(std::array::from_fn(|k| (k == (axis + 2) % 3) as u8 as f32)),
            );
            let b = pos.len() as u32;
            for (a, c) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                pos.push((n + u * a + v * c) * h);
            }
            if sign > 0.0 {
                idx.extend([b, b + 1, b + 2, b, b + 2, b + 3]);
            } else {
                idx.extend([b, b + 2, b + 1, b, b + 3, b + 2]);
            }
        }
    }
    (pos, idx)
}

/// A leaf: an ellipse of the given length (along +X from the origin) and width, bent down
/// along its length, as a fan of `segments · 2` triangles.
fn leaf_mesh(length: f32, width: f32, segments: usize) -> (Vec<Vec3>, Vec<Vec3>, Vec<u32>) {
    let bend = |x: f32| -0.35 * length * (x / length).powi(2);
    let centre = Vec3::new(0.5 * length, bend(0.5 * length), 0.0);
    let mut pos = vec![centre];
    for k in 0..2 * segments {
        let a = std::f32::consts::PI * k as f32 / segments as f32;
        let x = 0.5 * length * (1.0 - a.cos());
        pos.push(Vec3::new(x, bend(x), 0.5 * width * a.sin()));
    }
    let nrm = pos
        .iter()
        .map(|p| Vec3::new(0.7 * p.x / length, 1.0, 0.0).normalize())
        .collect();
    let ring = 2 * segments as u32;
    let idx = (0..ring)
        .flat_map(|k| [0, 1 + (k + 1) % ring, 1 + k])
        .collect();
    (pos, nrm, idx)
}

/// A unit UV sphere with smooth normals.
fn uv_sphere(seg: u32, rings: u32) -> (Vec<Vec3>, Vec<Vec3>, Vec<u32>) {
    let mut pos = Vec::new();
    for r in 0..=rings {
        let th = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=seg {
            let ph = 2.0 * std::f32::consts::PI * s as f32 / seg as f32;
            pos.push(Vec3::new(
                th.sin() * ph.cos(),
                th.cos(),
                th.sin() * ph.sin(),
            ));
        }
    }
    let w = seg + 1;
    let mut idx = Vec::new();
    for r in 0..rings {
        for s in 0..seg {
            let (a, b, c, d) = (
                r * w + s,
                r * w + s + 1,
                (r + 1) * w + s,
                (r + 1) * w + s + 1,
            );
            idx.extend([a, b, d, a, d, c]);
        }
    }
    (pos.clone(), pos, idx)
}
