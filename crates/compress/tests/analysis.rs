//! The flatland theory of §2.1 and the analysis curves.

mod common;

use std::f64::consts::PI;

use compress::CompressSettings;
use compress::analysis::{
    FlatlandLobe, cost_vs_block_size, dimensionality, dimensionality_vs_area,
    flatland_dimensionality, flatland_spectrum,
};
use compress::mu::loglog_slope;

/// Eq. (8), Fig. 4: the sorted Toeplitz eigenvalues follow the sorted truncated DFT of g.
/// The step's `g = π − |x|` does not decay inside the patch, so eq. (8)'s summability condition
/// (footnote 5) fails for it and it is not compared. (The match is asymptotic in the patch width over the lobe width: at β = π/4 the Phong
/// s = 50 curves still differ by 15 % of λ0, at π/2 by 8 %.)
#[test]
fn flatland_eigenvalues_match_the_dft() -> anyhow::Result<()> {
    for (lobe, beta) in [
        (FlatlandLobe::Phong { s: 50.0 }, PI / 2.0),
        (FlatlandLobe::Phong { s: 200.0 }, PI / 4.0),
    ] {
        let s = flatland_spectrum(lobe, 400, beta)?;
        let top = s.eigenvalues[0];
        let mut worst = 0.0f64;
        for k in 0..40 {
            worst = worst.max((s.eigenvalues[k] - s.dft[k]).abs() / top);
        }
        eprintln!(
            "{lobe:?} β {beta:.3}: λ0 {top:.4} dft0 {:.4} worst top-40 gap {worst:.4}",
            s.dft[0]
        );
        assert!(
            worst < 0.1,
            "{lobe:?} β={beta}: eigenvalues differ from the DFT by {worst} of λ0"
        );
        // Same bandwidth (0.1 % of the energy left out, the paper's footnote 6).
        let (ne, nd) = (
            dimensionality(&s.eigenvalues, 0.999) as f64,
            dimensionality(&s.dft, 0.999) as f64,
        );
        eprintln!("  bandwidth: eigenvalues {ne} DFT {nd}");
        assert!(
            (ne - nd).abs() <= 0.1 * ne + 1.0,
            "bandwidth {ne} vs DFT {nd}"
        );
        // The totals agree exactly (trace = p g_0 = Σ DFT).
        let (te, td): (f64, f64) = (s.eigenvalues.iter().sum(), s.dft.iter().sum());
        assert!((te - td).abs() < 1e-8 * te.abs());
    }
    Ok(())
}

/// Fig. 5: dimensionality grows with β, with log–log slope near 1 for large β.
#[test]
fn flatland_dimensionality_slope_tends_to_one() -> anyhow::Result<()> {
    // Up to β = π/2: at β = π the patch is the whole circle and the curve saturates.
    let betas: Vec<f64> = (0..6).map(|k| PI / 64.0 * 2f64.powi(k)).collect();
    for (lobe, lo, hi) in [
        (FlatlandLobe::Step, 0.85, 1.15),
        (FlatlandLobe::Phong { s: 50.0 }, 0.7, 1.15),
    ] {
        let c = flatland_dimensionality(lobe, &betas, 60.0, 0.999)?;
        let big: Vec<(f64, f64)> = c
            .points
            .iter()
            .skip(3)
            .map(|p| (p.size, p.n as f64))
            .collect();
        let small: Vec<(f64, f64)> = c
            .points
            .iter()
            .take(3)
            .map(|p| (p.size, p.n as f64))
            .collect();
        let (sb, ss) = (
            loglog_slope(&big).unwrap_or(0.0),
            loglog_slope(&small).unwrap_or(0.0),
        );
        eprintln!(
            "{lobe:?}: {:?} slope small β {ss:.3} large β {sb:.3}",
            c.points.iter().map(|p| p.n).collect::<Vec<_>>()
        );
        assert!(
            c.points.windows(2).all(|w| w[1].n >= w[0].n),
            "dimensionality must grow with β"
        );
        assert!(
            (lo..=hi).contains(&sb),
            "{lobe:?}: large-β slope {sb} not near 1"
        );
    }
    Ok(())
}

#[test]
fn dimensionality_grows_with_patch_area() -> anyhow::Result<()> {
    let src = common::structured(32, 32, 6, 40.0);
    let c = dimensionality_vs_area(&src, (16, 16), &[1, 2, 4, 8, 16, 32], 0.9995)?;
    eprintln!("{c:?}");
    assert_eq!(c.points.len(), 6);
    assert_eq!(c.points[0].n, 1);
    assert!(
        c.points
            .windows(2)
            .all(|w| w[1].n >= w[0].n && w[1].area > w[0].area)
    );
    let s = c.slope.ok_or_else(|| anyhow::anyhow!("no slope"))?;
    assert!(s > 0.2 && s < 1.1, "slope {s}");
    Ok(())
}

/// Fig. 9a: the global-to-local term falls and the local-to-pixel term rises with block size.
#[test]
fn cost_terms_move_in_opposite_directions() -> anyhow::Result<()> {
    let src = common::structured(32, 32, 6, 40.0);
    let settings = CompressSettings {
        tile: 32,
        ..Default::default()
    };
    let pts = cost_vs_block_size(&src, &settings, &[2, 4, 8, 16, 32])?;
    for p in &pts {
        eprintln!(
            "B {} blocks {} N-term {:.2} p-term {:.2} total {:.2}",
            p.param, p.blocks, p.global_term_per_pixel, p.pixel_term_per_pixel, p.cost_per_pixel
        );
        assert!((p.global_term_per_pixel + p.pixel_term_per_pixel - p.cost_per_pixel).abs() < 1e-9);
        assert!(p.rel_error <= 0.05);
    }
    assert!(
        pts.windows(2)
            .all(|w| w[1].global_term_per_pixel < w[0].global_term_per_pixel)
    );
    assert!(
        pts.windows(2)
            .all(|w| w[1].pixel_term_per_pixel > w[0].pixel_term_per_pixel)
    );
    Ok(())
}
