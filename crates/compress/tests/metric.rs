//! The d-metric (paper eqs. 19–23) decides splits as the equations say.

use compress::metric::{cost, d_metric, mu, split_gain};
use compress::{CompressSettings, DenseSource, Method, compress};

#[test]
fn d_metric_matches_the_closed_form() {
    // μ = 12/(4·10) = 0.3: d = 0.7·10·64 + (1 − 1.2)·10·100 = 448 − 200 = 248.
    assert!((d_metric(10, 64, &[3, 3, 3, 3], 100) - 248.0).abs() < 1e-9);
    // μ = 0.8: d = 0.2·640 + (1 − 3.2)·1000 = −2072.
    assert!((d_metric(10, 64, &[8, 8, 8, 8], 100) + 2072.0).abs() < 1e-9);
    assert_eq!(mu(10, &[8, 8, 8, 8]), Some(0.8));
    assert_eq!(mu(0, &[0, 0]), None);
    assert_eq!(d_metric(0, 64, &[0, 0, 0, 0], 100), 0.0);
    // With equal children, c − c′ (eq. 22) equals eq. (23).
    for nj in [[1, 2, 3, 4], [5, 5, 5, 5], [0, 9, 2, 7]] {
        let ch: Vec<(usize, usize)> = nj.iter().map(|&n| (n, 16)).collect();
        assert!((split_gain(6, 64, &ch, 50) - d_metric(6, 64, &nj, 50)).abs() < 1e-9);
    }
    assert_eq!(cost(3, 10, 7), 51.0);
}

/// 4 × 4 image, 6 lights. Each pixel's row is a combination of four orthogonal light patterns.
fn image(rows: impl Fn(usize, usize) -> [f32; 4]) -> DenseSource {
    let l = 6;
    let mut t = vec![0.0f32; 16 * l];
    for y in 0..4 {
        for x in 0..4 {
            let c = rows(x, y);
            for k in 0..4 {
                t[(y * 4 + x) * l + k] = c[k];
            }
        }
    }
    DenseSource {
        width: 4,
        height: 4,
        lights: l,
        t,
        mask: Vec::new(),
    }
}

fn settings() -> CompressSettings {
    CompressSettings {
        tolerance: 1e-4,
        tile: 4,
        min_block: 2,
        ..Default::default()
    }
}

#[test]
fn splitting_pays_when_each_quadrant_is_rank_one() -> anyhow::Result<()> {
    // Quadrant q uses pattern q only: parent n = 4, children n = 1, μ = 1/4,
    // d = (3/4)·4·16 + 0 = 48 > 0.
    let src = image(|x, y| {
        let q = (y / 2) * 2 + x / 2;
        let mut c = [0.0; 4];
        c[q] = 1.0 + (x + 3 * y) as f32 * 0.1;
        c
    });
    assert!(d_metric(4, 16, &[1, 1, 1, 1], 4) > 0.0);
    let (m, r) = compress(&src, &settings(), &|_| {})?;
    assert_eq!(m.n_global, 4);
    assert_eq!(m.blocks.len(), 4, "{:?}", m.blocks);
    assert!(m.blocks.iter().all(|b| b.n == 1 && b.p == 4));
    assert_eq!(m.cost_total(), 4 * (4 + 4));
    assert_eq!(r.splits_taken, 1);
    Ok(())
}

#[test]
fn splitting_does_not_pay_when_every_quadrant_is_full_rank() -> anyhow::Result<()> {
    // Every quadrant holds all four patterns: children n = 4, μ = 1, d = (1 − 4)·4·4 < 0.
    let src = image(|x, y| {
        let mut c = [0.1; 4];
        c[x % 2 + 2 * (y % 2)] = 1.0 + (x + y) as f32 * 0.05;
        c
    });
    assert!(d_metric(4, 16, &[4, 4, 4, 4], 4) < 0.0);
    let (m, r) = compress(&src, &settings(), &|_| {})?;
    assert_eq!(m.blocks.len(), 1, "{:?}", m.blocks);
    assert_eq!((m.blocks[0].n, m.blocks[0].p), (4, 16));
    assert_eq!(r.splits_taken, 0);
    assert!(r.splits_tried >= 1);
    // The same matrix cut into fixed 2 × 2 blocks costs more, as d < 0 said.
    let fixed = CompressSettings {
        method: Method::Blocks(2),
        ..settings()
    };
    let (mf, _) = compress(&src, &fixed, &|_| {})?;
    assert!(mf.cost_total() > m.cost_total());
    Ok(())
}

/// With one μ at every scale, the scale-local p* is eq. (27) exactly (wherever it falls among
/// the measured areas); with μ falling towards small blocks, it sits where the split stops
/// paying.
#[test]
fn scale_local_p_star_matches_eq_27_for_a_constant_mu() {
    use compress::mu::{p_star, p_star_scale_local};
    let areas = [16.0, 64.0, 256.0, 1024.0];
    for mu in [0.3, 0.4, 0.5, 0.6] {
        let want = p_star(100, mu, 4.0).unwrap_or(f64::NAN);
        let got = p_star_scale_local(100, &areas, &[mu; 3], 4.0).unwrap_or(f64::NAN);
        assert!((got / want - 1.0).abs() < 1e-9, "μ {mu}: {got} vs {want}");
    }
    // N = 20: splitting 1024 pays (μ = 0.3: p* = 5.7 < 1024), splitting 256 does not
    // (μ = 0.9: p* = 520 > 256), so the crossing lies between 256 and 1024, and the best
    // fixed block is 256.
    let got = p_star_scale_local(20, &areas, &[0.9, 0.9, 0.3], 4.0).unwrap_or(f64::NAN);
    assert!(got > 256.0 && got < 1024.0, "{got}");
    // Every split pays: p* from the smallest scale; none pays: from the largest.
    let all = p_star_scale_local(20, &areas, &[0.3, 0.3, 0.3], 4.0).unwrap_or(f64::NAN);
    assert!((all - p_star(20, 0.3, 4.0).unwrap_or(f64::NAN)).abs() < 1e-9);
    let none = p_star_scale_local(20, &areas, &[0.9, 0.9, 0.95], 4.0).unwrap_or(f64::NAN);
    assert!((none - p_star(20, 0.95, 4.0).unwrap_or(f64::NAN)).abs() < 1e-9);
}

/// `p_opt` is the minimum of the constant-μ cost per pixel `p^s (1 + N/p)` (found here by a
/// fine scan, an independent reference), and lies between eq. (27)'s `p*/r` and `p*`.
#[test]
fn p_opt_is_the_minimum_of_the_constant_mu_cost_model() {
    use compress::mu::{mu_from_slope, p_opt, p_star};
    let n_global = 150;
    for s in [0.3, 0.5, 0.6, 0.75, 0.9] {
        let cost = |p: f64| p.powf(s) * (1.0 + n_global as f64 / p);
        let (mut best, mut arg) = (f64::INFINITY, 0.0);
        for k in 0..200_000 {
            let p = 0.01 * (1.0 + k as f64 * 1e-4).powi(5);
            if cost(p) < best {
                (best, arg) = (cost(p), p);
            }
        }
        let got = p_opt(n_global, s).unwrap_or(f64::NAN);
        assert!(
            (got - arg).abs() <= 1e-3 * arg,
            "s = {s}: p_opt {got} vs scanned minimum {arg}"
        );
        for r in [2.0, 4.0] {
            let ps = p_star(n_global, mu_from_slope(s, r), r).unwrap_or(f64::NAN);
            assert!(
                ps / r <= got && got <= ps,
                "s = {s}, r = {r}: p_opt {got} outside [p*/r, p*] = [{}, {ps}]",
                ps / r
            );
        }
    }
    assert_eq!(p_opt(150, 1.2), Some(0.0));
    assert_eq!(p_opt(150, 0.0), None);
}
