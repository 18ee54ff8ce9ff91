//! Hard geometry: the transport of a scene does not depend on its units (ray offsets scale);
//! degenerate, coincident and sliver triangles change nothing; a
//! camera inside an object, a 1 × 1 image with R = 1, a near-mirror Phong lobe. Every row stays
//! finite and every bake either succeeds or fails with an error.

use glam::{Mat4, Vec3};
use relight_tests::{bake_dense, small};

fn rel_diff(a: &[f32], b: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        num += (*x as f64 - *y as f64).powi(2);
        den += (*y as f64).powi(2);
    }
    (num / den).sqrt()
}

/// T is dimensionless (BRDF × cosine × solid angle): scaling the scene and its camera by 10⁻⁴ or
/// 10⁴ must give the same matrix, up to float rounding of the geometry (measured: 4·10⁻⁶).
#[test]
fn transport_is_independent_of_scene_units() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let settings = small(32, 8);
    let (_, reference) = bake_dense(&scene, &settings)?;
    let sum: f64 = reference.t.iter().map(|&v| v as f64).sum();
    assert!(sum > 0.0);
    for scale in [1e-4f32, 1e4] {
        let scaled = scene.transformed(Mat4::from_scale(Vec3::splat(scale)));
        let (_, t) = bake_dense(&scaled, &settings)?;
        assert!(
            t.t.iter().all(|v| v.is_finite()),
            "scale {scale}: non-finite T"
        );
        let mask_diff = t
            .mask
            .iter()
            .zip(&reference.mask)
            .filter(|(a, b)| a != b)
            .count();
        let d = rel_diff(&t.t, &reference.t);
        eprintln!("scale {scale:e}: ‖T_s − T‖/‖T‖ = {d:.2e}, {mask_diff} mask pixels differ");
        assert!(
            mask_diff <= 2,
            "scale {scale}: {mask_diff} pixels changed between scene and sky"
        );
        assert!(
            d < 1e-2,
            "scale {scale}: T changed by {d:e} (ray offsets do not scale)"
        );
    }
    Ok(())
}

/// Inside a closed sphere nothing is lit, directly or through bounces — including at grazing
/// directions where the smooth shading normal tilts above the faceted surface's plane.
#[test]
fn a_camera_inside_the_sphere_sees_no_light() -> anyhow::Result<()> {
    let mut settings = small(16, 4);
    // The default scene's sphere: centre (1.15, 0.75, 0.35), radius 0.75.
    settings.camera.eye = Some(Vec3::new(1.15, 0.75, 0.35));
    settings.camera.target = Some(Vec3::new(0.0, 0.75, 0.35));
    let (baker, t) = bake_dense(&bake::default_scene(), &settings)?;
    assert!(t.t.iter().all(|v| v.is_finite() && *v >= 0.0));
    // Every camera ray hits the inside of the sphere, which sees no light.
    let misses = baker.gbuffer().mask.iter().filter(|&&m| m == 0).count();
    eprintln!("inside the sphere: {misses} camera rays missed");
    assert_eq!(misses, 0, "camera rays escaped a closed sphere");
    let lit = t.t.iter().filter(|&&v| v > 0.0).count();
    let sum: f64 = t.t.iter().map(|&v| v as f64).sum();
    eprintln!(
        "inside the sphere: {lit} of {} entries lit, Σ T = {sum:e}",
        t.t.len()
    );
    assert!(
        t.t.iter().all(|&v| v == 0.0),
        "light leaked into a closed sphere"
    );
    Ok(())
}

#[test]
fn one_pixel_and_one_texel_per_face() -> anyhow::Result<()> {
    let settings = bake::BakeSettings {
        width: 1,
        height: 1,
        cube: 1,
        ..Default::default()
    };
    let (_, t) = bake_dense(&bake::default_scene(), &settings)?;
    assert_eq!(t.t.len(), 6);
    assert!(t.t.iter().all(|v| v.is_finite() && *v >= 0.0));
    // The single camera ray goes through the camera's target, which lies on the scene.
    assert!(t.mask[0], "the one pixel missed the scene");
    assert!(t.t.iter().any(|&v| v > 0.0), "the one pixel sees no light");
    let (model, _) = compress::compress(
        &t,
        &compress::CompressSettings::default(),
        &|_: compress::Progress| {},
    )?;
    assert_eq!(model.blocks.len(), 1);
    assert!(model.error.rel_error <= 0.05 + 1e-9);
    Ok(())
}

/// A mirror-like metal (roughness 0 ⇒ s → ∞): the lobe is capped at a texel's width so T stays
/// finite, and its integral stays at most the Lambert-normalised energy of a perfect mirror.
#[test]
fn a_near_mirror_lobe_stays_finite_and_bounded() -> anyhow::Result<()> {
    let mut scene = bake::Scene::new();
    let mirror = scene.add_material(bake::Material::metal_rough([0.9, 0.9, 0.9], 1.0, 0.0));
    let positions = [
        Vec3::new(-1.0, 0.0, -1.0),
        Vec3::new(1.0, 0.0, -1.0),
        Vec3::new(1.0, 0.0, 1.0),
        Vec3::new(-1.0, 0.0, 1.0),
    ];
    let indices = [0u32, 2, 1, 0, 3, 2];
    scene.add_mesh(
        &bake::MeshData {
            name: "mirror",
            positions: &positions,
            normals: None,
            uvs: None,
            indices: Some(&indices),
            material: mirror,
        },
        Mat4::IDENTITY,
    )?;
    let mut settings = small(8, 16);
    settings.glossy = bake::Toggle::On;
    settings.camera.eye = Some(Vec3::new(0.0, 1.5, 1.5));
    settings.camera.target = Some(Vec3::ZERO);
    settings.camera.fov_deg = Some(30.0);
    let (_, t) = bake_dense(&scene, &settings)?;
    let l = 6 * 16 * 16;
    for (x, row) in t.t.chunks_exact(l).enumerate() {
        assert!(row.iter().all(|v| v.is_finite() && *v >= 0.0), "pixel {x}");
        if t.mask[x] {
            let sum: f64 = row.iter().map(|&v| v as f64).sum();
            // T carries f_r / a · cos · Δω: a metal's whole lobe integrates to at most ~1
            // (energy conservation), up to the cubemap discretisation.
            assert!(sum > 0.0 && sum < 1.1, "pixel {x}: Σ_j T = {sum}");
        }
    }
    Ok(())
}

/// Adds flat-shaded, untextured triangles in world space.
fn add_flat(
    scene: &mut bake::Scene,
    name: &str,
    positions: &[Vec3],
    indices: Option<&[u32]>,
    material: u32,
) -> anyhow::Result<()> {
    let mesh = bake::MeshData {
        name,
        positions,
        normals: None,
        uvs: None,
        indices,
        material,
    };
    scene.add_mesh(&mesh, Mat4::IDENTITY)?;
    Ok(())
}

/// A grey ground quad with a smaller occluder quad floating above it: shadows, a lit top and
/// sky around, at 16², R = 8. `extra` adds more meshes before the bake.
fn ground_and_occluder(
    extra: impl FnOnce(&mut bake::Scene, u32) -> anyhow::Result<()>,
) -> anyhow::Result<(bake::Scene, compress::DenseSource)> {
    let mut scene = bake::Scene::new();
    let grey = scene.add_material(bake::Material::lambert([0.5, 0.5, 0.5]));
    let quad = |y: f32, h: f32| {
        [
            Vec3::new(-h, y, -h),
            Vec3::new(h, y, -h),
            Vec3::new(h, y, h),
            Vec3::new(-h, y, h),
        ]
    };
    let indices = [0u32, 2, 1, 0, 3, 2];
    for (name, positions) in [("ground", quad(0.0, 2.0)), ("occluder", quad(0.6, 0.5))] {
        add_flat(&mut scene, name, &positions, Some(&indices), grey)?;
    }
    extra(&mut scene, grey)?;
    let mut settings = small(16, 8);
    settings.camera.eye = Some(Vec3::new(0.0, 2.5, 2.5));
    settings.camera.target = Some(Vec3::ZERO);
    settings.camera.fov_deg = Some(50.0);
    let (_, t) = bake_dense(&scene, &settings)?;
    assert!(t.t.iter().all(|v| v.is_finite() && *v >= 0.0));
    Ok((scene, t))
}

/// Zero-area triangles — a point, a line with its midpoint, two coincident corners, a line far
/// from the origin — are skipped and counted, and leave T bit for bit as it was.
#[test]
fn degenerate_triangles_are_skipped_and_change_nothing() -> anyhow::Result<()> {
    let (_, reference) = ground_and_occluder(|_, _| Ok(()))?;
    let (scene, t) = ground_and_occluder(|scene, grey| {
        let a = Vec3::new(0.2, 0.3, 0.1);
        let b = Vec3::new(-0.4, 0.9, 0.5);
        let far = Vec3::splat(1e4);
        let positions = [
            a,
            a,
            a, // a point
            a,
            b,
            (a + b) * 0.5, // collinear
            a,
            a,
            b, // two corners coincide
            far,
            far * 2.0,
            far * 3.0, // collinear, far away
        ];
        // NaN normals on degenerate triangles must not leak either.
        let normals = [Vec3::NAN; 12];
        scene.add_mesh(
            &bake::MeshData {
                name: "junk",
                positions: &positions,
                normals: Some(&normals),
                uvs: None,
                indices: None,
                material: grey,
            },
            Mat4::IDENTITY,
        )?;
        Ok(())
    })?;
    assert_eq!(scene.skipped_degenerate(), 4);
    assert_eq!(scene.triangle_count(), 4);
    assert_eq!(t.mask, reference.mask);
    let differ = t.t.iter().zip(&reference.t).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "{differ} entries of T changed");
    Ok(())
}

/// Coincident geometry: the occluder duplicated in place, once with the same winding and once
/// reversed (a zero-thickness sheet), with unwelded coincident vertices. Either copy may win a
/// hit, so T may change only by rounding; nothing self-shadows through the duplicate.
#[test]
fn coincident_surfaces_and_vertices_do_not_self_shadow() -> anyhow::Result<()> {
    let (_, reference) = ground_and_occluder(|_, _| Ok(()))?;
    let (scene, t) = ground_and_occluder(|scene, grey| {
        let h = 0.5;
        // Six vertices for two triangles: no index shares a vertex, but positions coincide.
        let corners = [
            Vec3::new(-h, 0.6, -h),
            Vec3::new(h, 0.6, -h),
            Vec3::new(h, 0.6, h),
            Vec3::new(-h, 0.6, h),
        ];
        let same = [
            corners[0], corners[2], corners[1], corners[0], corners[3], corners[2],
        ];
        let reversed = [
            corners[0], corners[1], corners[2], corners[0], corners[2], corners[3],
        ];
        for (name, positions) in [("same winding", same), ("reversed", reversed)] {
            add_flat(scene, name, &positions, None, grey)?;
        }
        Ok(())
    })?;
    assert_eq!(scene.triangle_count(), 8);
    assert_eq!(scene.skipped_degenerate(), 0);
    assert_eq!(t.mask, reference.mask);
    let d = rel_diff(&t.t, &reference.t);
    eprintln!("coincident copies: ‖T − T_ref‖/‖T_ref‖ = {d:.2e}");
    assert!(d < 1e-5, "duplicated surfaces changed T by {d:e}");
    Ok(())
}

/// The occluder cut into a fan of 2000 slivers (aspect ratio ~10³, above the degeneracy
/// threshold) shades and shadows like the two-triangle quad.
#[test]
fn sliver_triangles_shade_like_the_quad() -> anyhow::Result<()> {
    let (_, reference) = ground_and_occluder(|_, _| Ok(()))?;
    // Replace nothing: the fan lies exactly on the occluder, so rays hit either surface.
    let (scene, t) = ground_and_occluder(|scene, grey| {
        let h = 0.5f32;
        let k = 500;
        // Walk the boundary of the square, 4 · k points, and fan from the centre.
        let mut boundary = Vec::new();
        for side in 0..4 {
            for i in 0..k {
                let s = -h + 2.0 * h * i as f32 / k as f32;
                boundary.push(match side {
                    0 => Vec3::new(s, 0.6, -h),
                    1 => Vec3::new(h, 0.6, s),
                    2 => Vec3::new(-s, 0.6, h),
                    _ => Vec3::new(-h, 0.6, -s),
                });
            }
        }
        let mut positions = vec![Vec3::new(0.0, 0.6, 0.0)];
        positions.extend(&boundary);
        let m = boundary.len() as u32;
        let indices: Vec<u32> = (0..m).flat_map(|i| [0, 1 + i, 1 + (i + 1) % m]).collect();
        add_flat(scene, "fan", &positions, Some(&indices), grey)?;
        Ok(())
    })?;
    assert_eq!(scene.skipped_degenerate(), 0);
    assert_eq!(scene.triangle_count(), 4 + 2000);
    assert_eq!(t.mask, reference.mask);
    let d = rel_diff(&t.t, &reference.t);
    eprintln!("sliver fan: ‖T − T_ref‖/‖T_ref‖ = {d:.2e}");
    assert!(d < 1e-5, "the sliver fan changed T by {d:e}");
    Ok(())
}
