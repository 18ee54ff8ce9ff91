//! bake → compress on real scenes: the compressed model against the uncompressed T it came from.

use compress::{CompressSettings, Method};
use relight_tests::{assets_dir, bake_dense, reconstruct, rel_frobenius, small};

fn no_progress(_: compress::Progress) {}

fn check_tolerances(scene: &bake::Scene, width: u32, cube: usize) -> anyhow::Result<()> {
    let (_baker, dense) = bake_dense(scene, &small(width, cube))?;
    for tol in [0.2, 0.1, 0.05, 0.02] {
        let cs = CompressSettings {
            tolerance: tol,
            ..Default::default()
        };
        let (model, _report) = compress::compress(&dense, &cs, &no_progress)?;
        let measured = rel_frobenius(&model, &reconstruct(&model), &dense.t);
        assert!(
            measured <= tol * (1.0 + 1e-6),
            "tolerance {tol}: measured ‖T − T̃‖/‖T‖ = {measured}"
        );
        assert!(
            (measured - model.error.rel_error).abs() <= 1e-4 * tol.max(measured),
            "tolerance {tol}: measured {measured} but the model reports {}",
            model.error.rel_error
        );
        assert!(
            model.cost_per_pixel() < model.n_global as f64,
            "tolerance {tol}: adaptive cost {} per pixel is not below N = {}",
            model.cost_per_pixel(),
            model.n_global
        );
    }
    Ok(())
}

#[test]
fn default_scene_meets_every_tolerance() -> anyhow::Result<()> {
    check_tolerances(&bake::default_scene(), 48, 8)
}

#[test]
fn real_scene_meets_every_tolerance() -> anyhow::Result<()> {
    let scene = bake::load_scene(&assets_dir().join("scenes/Suzanne/Suzanne.gltf"))?;
    check_tolerances(&scene, 40, 8)
}

/// Sweeps fixed block sizes and CPCA cluster counts (paper Fig. 9a, b) and checks that each
/// adaptive method lands at or below the bottom of the curve it generalises: the quadtree (r = 4)
/// below every fixed block size, adaptive binary CPCA (r = 2, the paper's §5.2 algorithm) at or
/// within 5 % of the best CPCA cluster count, both well below global PCA (N); and that the
/// predicted best block area (the minimum of the constant-μ cost model, `p_opt`, μ from the §5.1
/// slope estimate) costs within 5 % of the best fixed block of a sweep in steps of about √2
/// (the curve is flat near its minimum, so the size itself is loosely determined; the sizes
/// are printed), with eq. 27's p* (where a block and its four children cost the same) above it.
fn adaptive_beats_sweeps(scene: &bake::Scene, width: u32, cube: usize) -> anyhow::Result<()> {
    let (_baker, dense) = bake_dense(scene, &small(width, cube))?;
    let cost = |method: Method| -> anyhow::Result<(f64, compress::CompressReport)> {
        let cs = CompressSettings {
            tolerance: 0.05,
            method,
            ..Default::default()
        };
        let (model, report) = compress::compress(&dense, &cs, &no_progress)?;
        Ok((model.cost_per_pixel(), report))
    };
    let (adaptive, report) = cost(Method::Adaptive)?;
    let (binary, _) = cost(Method::CpcaAdaptive)?;
    let n_global = report.n_global as f64;
    let mut best_fixed = (f64::INFINITY, 0);
    let mut curve = Vec::new();
    for b in [2, 3, 4, 6, 8, 11, 16, 23, 32] {
        let (c, _) = cost(Method::Blocks(b))?;
        eprintln!("blocks:{b:<3} cost/pixel {c:.2}");
        curve.push(((b * b) as f64, c));
        if c < best_fixed.0 {
            best_fixed = (c, b);
        }
    }
    let mut best_cpca = f64::INFINITY;
    for k in [4, 16, 64] {
        let (c, _) = cost(Method::Cpca(k))?;
        eprintln!("cpca:{k:<4} cost/pixel {c:.2}");
        best_cpca = best_cpca.min(c);
    }
    eprintln!(
        "N {n_global}, adaptive {adaptive:.2}, best fixed {:.2} (B = {}), cpca-adaptive {binary:.2}, \
         best CPCA {best_cpca:.2}, p* = {:?}",
        best_fixed.0, best_fixed.1, report.estimate.p_star
    );
    assert!(
        adaptive < best_fixed.0,
        "adaptive {adaptive} ≥ best fixed {best_fixed:?}"
    );
    assert!(
        binary <= best_cpca * 1.05,
        "cpca-adaptive {binary} more than 5 % above the best CPCA {best_cpca}"
    );
    for c in [adaptive, binary] {
        assert!(
            c < 0.9 * n_global,
            "adaptive cost {c} is not well below N = {n_global}"
        );
    }
    let p_best = (best_fixed.1 * best_fixed.1) as f64;
    let p_opt = report.estimate.p_opt.unwrap_or(f64::NAN);
    let p_star = report.estimate.p_star.unwrap_or(f64::NAN);
    // The sweep's cost at a block area, piecewise linear in ln p.
    let cost_at = |p: f64| -> f64 {
        let k = curve
            .windows(2)
            .position(|w| w[1].0 >= p)
            .unwrap_or(curve.len() - 2);
        let ((p0, c0), (p1, c1)) = (curve[k], curve[k + 1]);
        let t = ((p.ln() - p0.ln()) / (p1.ln() - p0.ln())).clamp(0.0, 1.0);
        c0 + t * (c1 - c0)
    };
    eprintln!(
        "best fixed block {p_best} px ({:.2}); p_opt {p_opt:.1} px ({:.2}), p* {p_star:.1} px ({:.2})",
        best_fixed.0,
        cost_at(p_opt),
        cost_at(p_star)
    );
    assert!(
        p_opt.is_finite() && cost_at(p_opt) <= 1.05 * best_fixed.0,
        "blocks of the predicted best area p_opt = {p_opt} cost {} per pixel, over 5 % above \
         the best fixed block ({p_best} px, {})",
        cost_at(p_opt),
        best_fixed.0
    );
    assert!(
        p_star >= p_opt,
        "eq. 27's p* = {p_star} below the cost minimum p_opt = {p_opt}"
    );
    Ok(())
}

#[test]
fn adaptive_is_near_the_minimum_on_the_default_scene() -> anyhow::Result<()> {
    adaptive_beats_sweeps(&bake::default_scene(), 64, 8)
}

#[test]
fn adaptive_is_near_the_minimum_on_a_real_scene() -> anyhow::Result<()> {
    let scene = bake::load_scene(&assets_dir().join("scenes/Suzanne/Suzanne.gltf"))?;
    adaptive_beats_sweeps(&scene, 64, 8)
}
