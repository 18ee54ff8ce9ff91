//! Closed-form checks of the transport rows (docs/design.md §4, §8).
//!
//! Discretisation: a row puts the integrand at texel centres times the texel's exact solid
//! angle. For a smooth integrand that is the midpoint rule on each texel, whose error is
//! `O(h²)` in the texel width `h = 2/R` of face coordinates. For the clamped cosine about a face
//! axis the hemisphere boundary falls on texel edges (R even), so no texel straddles it and the
//! error is the midpoint error alone. Measured: `Σ_j T − 1 = +0.33/R²` (5.2e-3 at R = 8, 1.3e-3
//! at R = 16); the tests assert `|Σ − 1| < 0.5/R²` and the factor ≈ 4 between R = 8 and 16.
//! For a Phong lobe `cos^s` the integrand's curvature at the peak grows like `s`, so the bound
//! becomes `0.1·s/R²` (measured 0.65/R² for s = 13.4, i.e. 0.05·s/R²).

mod common;

use std::f64::consts::PI;

use bake::{Baker, Bounces, Material, Scene, Toggle};
use common::*;
use glam::{DVec3, Vec3};

/// Plane `y = 0`, pure Lambert of albedo 0.5, seen straight down by a 1×1 camera.
fn open_plane(cube: usize) -> (Scene, bake::BakeSettings) {
    let mut scene = Scene::new();
    ground(&mut scene, 1000.0, Material::lambert([0.5, 0.4, 0.3]));
    let s = looking(
        Vec3::new(0.3, 2.0, 0.1),
        Vec3::new(0.3, 0.0, 0.1),
        1,
        1,
        cube,
        10.0,
    );
    (scene, s)
}

#[test]
fn open_plane_under_constant_sky_reflects_albedo() -> anyhow::Result<()> {
    let mut errors = Vec::new();
    for r in [8usize, 16] {
        let (scene, mut settings) = open_plane(r);
        for shadows in [Toggle::Auto, Toggle::On] {
            settings.shadows = shadows;
            let baker = Baker::new(&scene, &settings)?;
            assert_eq!(baker.gbuffer().mask, vec![1]);
            assert_eq!(baker.gbuffer().albedo, vec![[0.5, 0.4, 0.3]]);
            let rows = all_rows(&baker);
            let sum: f64 = rows.iter().map(|&v| v as f64).sum();
            // Independent f64 quadrature of (1/π) max(0, n·ω) with n = +Y.
            let q = quadrature(&baker, |d| d.y.max(0.0) / PI);
            assert!(
                (sum - q).abs() < 1e-5,
                "R={r}: bake {sum} vs quadrature {q}"
            );
            // B = a_x Σ_j T L₀ = a_x L₀ up to the midpoint-rule error, bounded by 0.5/R².
            let err = (sum - 1.0).abs();
            println!(
                "open plane R={r}: Σ T = {sum:.6}, 1 − Σ = {:.3e}, R²·err = {:.3}",
                1.0 - sum,
                err * (r * r) as f64
            );
            assert!(err < 0.5 / (r * r) as f64, "R={r}: Σ T = {sum}");
            // Nothing can occlude a point on an open plane: no shadow rays unless forced.
            let shadow = &baker.effect_report()[0];
            assert_eq!(shadow.on, shadows == Toggle::On);
            if shadows == Toggle::Auto {
                assert_eq!(shadow.rays, 0, "{}", shadow.reason);
            } else {
                assert!(shadow.rays > 0);
            }
            errors.push(err);
        }
    }
    // Second-order convergence: doubling R divides the error by about four.
    let ratio = errors[0] / errors[2];
    assert!((3.0..5.0).contains(&ratio), "errors {errors:?}");
    // 2×2 stratified sub-texels halve the sample spacing: again about a quarter of the error.
    let (scene, settings) = open_plane(8);
    let sub = Baker::new(
        &scene,
        &bake::BakeSettings {
            texel_samples: 4,
            camera_samples: 4,
            ..settings
        },
    )?;
    let sum: f64 = all_rows(&sub).iter().map(|&v| v as f64).sum();
    let ratio = errors[0] / (sum - 1.0).abs();
    println!("open plane R=8, 4 sub-texels: Σ T = {sum:.6}");
    assert!(
        (3.0..5.0).contains(&ratio),
        "Σ T = {sum}, error ratio {ratio}"
    );
    Ok(())
}

/// Plane `y = 0` and a tall wall `x = 0` (both pure Lambert), seen straight down next to the
/// wall's foot. The wall hides every direction with `ω_x < 0`: by the mirror symmetry of the
/// clamped cosine about the wall's plane the visible cosine-weighted fraction is exactly 1/2.
fn wall_scene(cube: usize, wall_albedo: f32) -> (Scene, bake::BakeSettings) {
    let mut scene = Scene::new();
    ground(&mut scene, 1000.0, Material::lambert([0.5, 0.5, 0.5]));
    let w = scene.add_material(Material::lambert([wall_albedo; 3]));
    quad(
        &mut scene,
        Vec3::new(0.0, 0.0, -1000.0),
        Vec3::new(0.0, 1000.0, 0.0),
        Vec3::new(0.0, 0.0, 2000.0),
        w,
    );
    let mut s = looking(
        Vec3::new(0.05, 1.0, 0.0),
        Vec3::new(0.05, 0.0, 0.0),
        8,
        8,
        cube,
        2.0,
    );
    s.bounces = Bounces::Fixed(0);
    (scene, s)
}

#[test]
fn wall_foot_sees_half_the_cosine_weighted_sky() -> anyhow::Result<()> {
    let (scene, settings) = wall_scene(16, 0.8);
    let baker = Baker::new(&scene, &settings)?;
    assert!(baker.plan().shadows.on, "{}", baker.plan());
    assert!(baker.gbuffer().mask.iter().all(|&m| m == 1));
    // Left to itself the plan sees the bright wall and bakes interreflection.
    let auto = Baker::new(
        &scene,
        &bake::BakeSettings {
            bounces: Bounces::Auto,
            ..settings.clone()
        },
    )?;
    assert!(auto.plan().interreflection.on, "{}", auto.plan());
    let rows = all_rows(&baker);
    let l = baker.cubemap().lights();
    let c = baker.cubemap();
    // Per texel: exactly the unoccluded clamped cosine (f64 twin).
    let reference: Vec<f64> = (0..l)
        .map(|j| {
            let d: DVec3 = c.direction(j);
            if d.x > 0.0 {
                d.y.max(0.0) / PI * c.solid_angle(j)
            } else {
                0.0
            }
        })
        .collect();
    for row in rows.chunks(l) {
        for (j, (&t, &r)) in row.iter().zip(&reference).enumerate() {
            assert!((t as f64 - r).abs() < 1e-6, "texel {j}: {t} vs {r}");
        }
        let sum: f64 = row.iter().map(|&v| v as f64).sum();
        // Half of the open-plane quadrature, which is within 0.5/R² of 1.
        assert!((sum - 0.5).abs() < 0.25 / 256.0, "Σ T = {sum}");
    }
    Ok(())
}

#[test]
fn one_bounce_off_the_wall_adds_a_quarter_of_its_albedo() -> anyhow::Result<()> {
    // x at the wall's foot sends half its cosine-weighted paths into the wall (k_d(x) = 1);
    // a wall point sees half the sky (the ground hides ω_y < 0), so each path that hits adds
    // a_w · 1/2 and the expected indirect row sum is a_w/4. The estimate is a mean over
    // 64 pixels × 16 paths of a Bernoulli(1/2) · a_w/2 variable: σ = (a_w/4)/√1024.
    let a_w = 0.8;
    let (scene, mut settings) = wall_scene(8, a_w as f32);
    let direct = all_rows(&Baker::new(&scene, &settings)?);
    settings.bounces = Bounces::Fixed(1);
    let baker = Baker::new(&scene, &settings)?;
    assert!(baker.plan().interreflection.on && baker.plan().bounces == 1);
    let both = all_rows(&baker);
    let pixels = 64.0;
    let indirect: f64 = both
        .iter()
        .zip(&direct)
        .map(|(&b, &d)| (b - d) as f64)
        .sum::<f64>()
        / pixels;
    let sigma = a_w / 4.0 / (1024f64).sqrt();
    println!(
        "indirect Σ = {indirect:.4} (expected {}, σ = {sigma:.4})",
        a_w / 4.0
    );
    assert!(
        (indirect - a_w / 4.0).abs() < 5.0 * sigma + 0.01,
        "indirect Σ = {indirect}, expected {}",
        a_w / 4.0
    );
    let report = baker.effect_report();
    assert!(report[2].rays > 0 && report[2].on);
    Ok(())
}

#[test]
fn phong_lobe_at_normal_incidence_integrates_to_its_weight() -> anyhow::Result<()> {
    // A metal (k_d = 0, k_s = 1) of roughness 0.6: α = 0.36, s = 2/α² − 2 ≈ 13.43. Viewed
    // along the normal, ρ = n and ∫ (s+2)/(2π) cos^s θ cos θ dω = 1.
    for r in [8usize, 16] {
        let mut scene = Scene::new();
        ground(
            &mut scene,
            1000.0,
            Material::metal_rough([0.9, 0.7, 0.5], 1.0, 0.6),
        );
        let settings = looking(Vec3::new(0.0, 2.0, 0.0), Vec3::ZERO, 1, 1, r, 10.0);
        let baker = Baker::new(&scene, &settings)?;
        assert!(baker.plan().glossy.on, "{}", baker.plan());
        let sum: f64 = all_rows(&baker).iter().map(|&v| v as f64).sum();
        let s = 2.0 / 0.36f64.powi(2) - 2.0;
        let q = quadrature(&baker, |d| {
            let c = d.y.max(0.0);
            (s + 2.0) / (2.0 * PI) * c.powf(s) * c
        });
        assert!(
            (sum - q).abs() < 1e-4 * q,
            "R={r}: bake {sum} vs quadrature {q}"
        );
        // Midpoint error of a lobe of width ~1/√s sampled at texel width ~π/(2R).
        let bound = 0.1 * s / (r * r) as f64;
        println!("phong R={r}: Σ T = {sum:.6} (bound {bound:.4})");
        assert!(
            (sum - 1.0).abs() < bound,
            "R={r}: Σ T = {sum} (bound {bound})"
        );
        assert!(baker.phong_evaluations() > 0);
    }
    Ok(())
}

/// A sharp metal lobe (s = 2/0.3⁴ − 2 ≈ 245, held to the R = 16 cube's (2R/π)² ≈ 104) under
/// an open sky: the row holds no subnormal entry (the lobe is read as zero below 2⁻¹⁰⁰ of its
/// peak, `Shading::lobe_cutoff`, where `cos^s` would underflow through the subnormal range),
/// `powf` runs only for the lights inside the cutoff, and the row still integrates the lobe
/// as the f64 quadrature of the whole lobe does.
#[test]
fn a_sharp_lobe_leaves_no_subnormal_entries() -> anyhow::Result<()> {
    let mut scene = Scene::new();
    ground(
        &mut scene,
        1000.0,
        Material::metal_rough([1.0, 1.0, 1.0], 1.0, 0.3),
    );
    let settings = looking(Vec3::new(0.0, 2.0, 0.0), Vec3::ZERO, 1, 1, 16, 10.0);
    let baker = Baker::new(&scene, &settings)?;
    assert!(baker.plan().glossy.on, "{}", baker.plan());
    let row = all_rows(&baker);
    let subnormal = row.iter().filter(|v| v.is_subnormal()).count();
    assert_eq!(subnormal, 0, "{subnormal} subnormal entries");
    let above = row.iter().filter(|&&v| v > 0.0).count();
    let lit = baker.cubemap().lights() / 2;
    assert!(
        baker.phong_evaluations() > 0 && (baker.phong_evaluations() as usize) < lit,
        "{} lobe evaluations for {lit} lights above the horizon ({above} non-zero)",
        baker.phong_evaluations()
    );
    let s = (2.0 / 0.3f64.powi(4) - 2.0).min((2.0 * 16.0 / PI).powi(2));
    let sum: f64 = row.iter().map(|&v| v as f64).sum();
    let q = quadrature(&baker, |d| {
        let c = d.y.max(0.0);
        (s + 2.0) / (2.0 * PI) * c.powf(s) * c
    });
    assert!((sum - q).abs() < 1e-4 * q, "bake {sum} vs quadrature {q}");
    Ok(())
}

/// The sharpest lobe the issue asks for: s = 10⁴ (roughness 0.1189), on a cube fine enough to
/// keep it (R = 160: s_max = (2R/π)² ≈ 1.04·10⁴). The f32 bake must match the f64 quadrature of
/// the same lobe, and integrate to 1 up to the midpoint error — no overflow of (s+2)/(2π), no
/// underflow turning the lobe into zeros, no NaN from powf.
#[test]
fn a_phong_exponent_of_ten_thousand_stays_exact() -> anyhow::Result<()> {
    let r = 160usize;
    let roughness = (2.0f64 / 10_002.0).sqrt().sqrt() as f32;
    let mut scene = Scene::new();
    ground(
        &mut scene,
        1000.0,
        Material::metal_rough([0.9, 0.7, 0.5], 1.0, roughness),
    );
    let settings = looking(Vec3::new(0.0, 2.0, 0.0), Vec3::ZERO, 1, 1, r, 10.0);
    let baker = Baker::new(&scene, &settings)?;
    assert!(baker.plan().glossy.on, "{}", baker.plan());
    let rows = all_rows(&baker);
    assert!(rows.iter().all(|v| v.is_finite() && *v >= 0.0));
    let lit = rows.iter().filter(|&&v| v > 0.0).count();
    // The lobe's 1/√s ≈ 0.01 rad covers a few dozen texels of width π/(2R) ≈ 0.0098.
    assert!(lit >= 20, "only {lit} texels carry the lobe");
    let sum: f64 = rows.iter().map(|&v| v as f64).sum();
    // The exponent exactly as the bake computes it, in f32.
    let a = (roughness * roughness).max(1e-4);
    let s = f64::from(2.0 / (a * a) - 2.0);
    assert!((s - 1e4).abs() < 5.0, "s = {s}");
    let q = quadrature(&baker, |d| {
        let c = d.y.max(0.0);
        (s + 2.0) / (2.0 * PI) * c.powf(s) * c
    });
    println!("phong s={s:.0} R={r}: Σ T = {sum:.6}, f64 quadrature {q:.6}, {lit} texels lit");
    assert!((sum - q).abs() < 1e-3 * q, "bake {sum} vs quadrature {q}");
    let bound = 0.1 * s / (r * r) as f64;
    assert!((sum - 1.0).abs() < bound, "Σ T = {sum} (bound {bound})");
    Ok(())
}

#[test]
fn lambert_only_scene_never_evaluates_phong() -> anyhow::Result<()> {
    let (scene, settings) = wall_scene(8, 0.8);
    let baker = Baker::new(&scene, &settings)?;
    assert!(!baker.plan().glossy.on, "{}", baker.plan());
    all_rows(&baker);
    assert_eq!(baker.phong_evaluations(), 0);
    // The counter does count: forcing the lobe on evaluates it.
    let forced = Baker::new(
        &scene,
        &bake::BakeSettings {
            glossy: Toggle::On,
            ..settings
        },
    )?;
    assert!(forced.plan().glossy.forced);
    let _ = all_rows(&forced);
    // Pure Lambert has k_s = 0, so even forced there is no lobe to evaluate.
    assert_eq!(forced.phong_evaluations(), 0);
    Ok(())
}

#[test]
fn mirrored_scene_gives_mirrored_transport() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let mirror = glam::Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
    let mirrored = scene.transformed(mirror);
    let settings = bake::BakeSettings {
        width: 16,
        height: 12,
        cube: 8,
        ..bake::BakeSettings::default()
    };
    let a = Baker::new(&scene, &settings)?;
    let b = Baker::new(&mirrored, &settings)?;
    assert_eq!(a.plan().glossy.on, b.plan().glossy.on);
    let (ta, tb) = (all_rows(&a), all_rows(&b));
    let c = a.cubemap();
    let l = c.lights();
    let flip: Vec<usize> = (0..l)
        .map(|j| {
            let d = c.direction(j);
            c.texel_of(DVec3::new(-d.x, d.y, d.z))
        })
        .collect();
    let (w, h) = (settings.width as usize, settings.height as usize);
    let (mut diff, mut norm) = (0.0f64, 0.0f64);
    for i in 0..h {
        for j in 0..w {
            let (p, q) = (i * w + j, i * w + (w - 1 - j));
            assert_eq!(a.gbuffer().mask[p], b.gbuffer().mask[q], "pixel ({i}, {j})");
            for k in 0..l {
                let (x, y) = (ta[p * l + k] as f64, tb[q * l + flip[k]] as f64);
                diff += (x - y).powi(2);
                norm += x * x;
            }
        }
    }
    let rel = (diff / norm).sqrt();
    println!("mirror: relative Frobenius difference {rel:.3e}");
    assert!(norm > 0.0 && rel < 1e-3, "relative difference {rel}");
    Ok(())
}
