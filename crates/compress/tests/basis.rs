//! The global basis count N: right where the answer is known (low rank plus noise), stable as
//! the sample grows, and the held-out estimate of the global loss close to the true loss.

mod common;

use compress::{CompressSettings, DenseSource, Method, TransportSource, compress};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// `rank` components with energies ∝ 1/(k+1) (the weakest holds ≈ 1/(rank·ln rank) of the
/// energy) plus white noise holding about `noise_frac` of it, on `w × h` pixels and
/// `l = 6 r²` lights.
fn low_rank_plus_noise(
    w: usize,
    h: usize,
    r: usize,
    rank: usize,
    noise_frac: f64,
    seed: u64,
) -> DenseSource {
    let l = 6 * r * r;
    let mut rng = Pcg64::seed_from_u64(seed);
    let b: Vec<f64> = (0..rank * l).map(|_| rng.random_range(-1.0..1.0)).collect();
    let sig: Vec<f64> = (0..rank).map(|k| (1.0 / (k as f64 + 1.0)).sqrt()).collect();
    // Per-entry signal variance: Σ σ_k² · E[a²] E[b²] = Σ σ_k² / 9.
    let signal_var: f64 = sig.iter().map(|s| s * s).sum::<f64>() / 9.0;
    let noise_amp = (3.0 * noise_frac * signal_var).sqrt();
    let mut t = vec![0.0f32; w * h * l];
    for p in 0..w * h {
        let a: Vec<f64> = (0..rank).map(|_| rng.random_range(-1.0..1.0)).collect();
        for j in 0..l {
            let s: f64 = (0..rank).map(|k| a[k] * sig[k] * b[k * l + j]).sum();
            t[p * l + j] = (s + noise_amp * rng.random_range(-1.0..1.0)) as f32;
        }
    }
    DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask: Vec::new(),
    }
}

/// 8 × 8 fixed blocks, no μ estimate, a first basis sample of `sample_rows` rows and the
/// stability tolerance `n_stable`: the settings every test here varies.
fn settings(sample_rows: usize, n_stable: f64) -> CompressSettings {
    CompressSettings {
        method: Method::Blocks(8),
        sample_rows,
        mu_centres: 0,
        n_stable,
        ..Default::default()
    }
}

/// Low rank 12 plus 0.01 % noise: the target loss (ε²/2 = 0.125 %) sits between the noise
/// and the weakest component (≈ 2.7 %), so the right N is 12, at every sample size.
#[test]
fn n_is_the_signal_rank_at_every_sample_size() -> anyhow::Result<()> {
    let src = low_rank_plus_noise(64, 64, 6, 12, 1e-4, 7);
    for sample_rows in [96, 256, 1024, 4096] {
        let (m, r) = compress(&src, &settings(sample_rows, compress::N_STABLE), &|_| {})?;
        eprintln!("sample {sample_rows}: N by sample {:?}", r.n_by_sample);
        assert_eq!(r.n_global, 12, "N at {sample_rows} sample rows");
        assert!(common::measured_error(&src, &m) <= 0.05 * (1.0 + 1e-6));
    }
    Ok(())
}

/// On the structured scene, from first samples of 512, 1024 and 2048 rows: the sample grows
/// (fourfold, then doubling) until N is stable (the last two sizes within `N_STABLE`, or every
/// row), N is within 5 % of the
/// N of every row (exact), and where the loss was estimated on held-out rows that estimate is
/// within 30 % of the true loss.
#[test]
fn n_is_stable_and_the_loss_estimate_is_close() -> anyhow::Result<()> {
    let src = common::structured(64, 64, 6, 40.0);
    let run = |sample_rows| compress(&src, &settings(sample_rows, compress::N_STABLE), &|_| {});
    let (_, all) = run(4096)?;
    assert!(!all.loss_estimated_on_held_out_rows);
    let mut held_out_runs = 0;
    for sample_rows in [512, 1024, 2048] {
        let (m, r) = run(sample_rows)?;
        let h = &r.n_by_sample;
        eprintln!(
            "first sample {sample_rows}: N by sample {h:?} (all rows {}), est. loss {:.4e} true {:.4e}",
            all.n_global, r.global_loss_estimate, r.global_loss
        );
        let sizes: Vec<usize> = h.iter().map(|x| x[0]).collect();
        // Fourfold from a first sample this small, then doublings, up to every row.
        let mut growths = vec![sample_rows];
        while growths.len() < sizes.len() {
            let g = if growths.len() == 1 {
                compress::FIRST_GROWTH
            } else {
                2
            };
            growths.push((growths[growths.len() - 1] * g).min(4096));
        }
        assert_eq!(sizes, growths, "nested growths from the first sample");
        let n = r.n_global;
        assert!(
            n.abs_diff(all.n_global) <= all.n_global / 20,
            "N {n} against all rows' {}",
            all.n_global
        );
        if r.loss_estimated_on_held_out_rows {
            held_out_runs += 1;
            let [.., [_, a], [_, b]] = h.as_slice() else {
                panic!("a held-out N from one sample size: {h:?}")
            };
            assert!(
                (*b as f64 - *a as f64).abs() <= compress::N_STABLE * *a as f64,
                "stopped with N {a} → {b}"
            );
            let est = r.global_loss_estimate / r.global_loss;
            assert!((0.7..=1.3).contains(&est), "loss estimate off by {est}");
        }
        assert!(common::measured_error(&src, &m) <= 0.05 * (1.0 + 1e-6));
    }
    assert!(held_out_runs > 0, "every run went to all rows");
    Ok(())
}

/// A first sample above 4096 rows is reached through nested doublings from 4096, each
/// warm-started from the last (`n_by_sample` lists them); the model still meets the tolerance,
/// and N from the 8192-row chain equals the signal rank as at every other size.
#[test]
fn a_large_first_sample_is_reached_by_warm_doublings() -> anyhow::Result<()> {
    let src = low_rank_plus_noise(96, 96, 4, 12, 1e-4, 11);
    let (m, r) = compress(&src, &settings(8192, compress::N_STABLE), &|_| {})?;
    eprintln!("N by sample {:?}", r.n_by_sample);
    let sizes: Vec<usize> = r.n_by_sample.iter().map(|h| h[0]).collect();
    assert_eq!(sizes, vec![4096, 8192], "the sample sizes fitted");
    assert_eq!(r.n_global, 12);
    assert_eq!(r.sample_rows, 8192);
    assert!(common::measured_error(&src, &m) <= 0.05 * (1.0 + 1e-6));
    Ok(())
}

/// `n_stable = ∞` stops at the first sample that leaves the blocks their budget (one size in
/// `n_by_sample` here, where the stability rule takes two); a negative or NaN one is refused.
#[test]
fn the_stability_rule_can_be_switched_off_and_is_validated() -> anyhow::Result<()> {
    let src = common::structured(64, 64, 6, 40.0);
    let run = |n_stable| compress(&src, &settings(1024, n_stable), &|_| {});
    let (_, stable) = run(compress::N_STABLE)?;
    let (m, first) = run(f64::INFINITY)?;
    eprintln!(
        "stable {:?}, first {:?}",
        stable.n_by_sample, first.n_by_sample
    );
    assert_eq!(first.n_by_sample.len(), 1, "{:?}", first.n_by_sample);
    assert!(stable.n_by_sample.len() >= 2, "{:?}", stable.n_by_sample);
    assert!(common::measured_error(&src, &m) <= 0.05 * (1.0 + 1e-6));
    for bad in [-0.1, f64::NAN] {
        let e = run(bad).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("n_stable"), "n_stable {bad}: {e}");
    }
    Ok(())
}

/// Lights no row reaches (below the floor of a real scene: 42 % of them on the default
/// scene) are left out of the Gram matrix, the eigen problem and the projection, exactly: the
/// basis has zero rows there, the Gram flops count only the reached lights, and the model
/// still meets its tolerance with the error the report gives.
#[test]
fn lights_no_row_reaches_are_left_out_exactly() -> anyhow::Result<()> {
    let mut src = common::structured(32, 32, 4, 40.0);
    let l = src.lights;
    let unlit = |j: usize| j % 3 == 1 || j < l / 4;
    for row in src.t.chunks_exact_mut(l) {
        for (j, x) in row.iter_mut().enumerate() {
            if unlit(j) {
                *x = 0.0;
            }
        }
    }
    let reached = (0..l).filter(|&j| !unlit(j)).count();
    let (m, r) = compress(&src, &settings(256, f64::INFINITY), &|_| {})?;
    let n = m.n_global as usize;
    for j in (0..l).filter(|&j| unlit(j)) {
        assert!(
            m.basis[j * n..(j + 1) * n].iter().all(|&v| v == 0.0),
            "basis row of unlit light {j}"
        );
    }
    // ⅘ of the sampled rows are fitted; each adds reached² to the Gram.
    let gram = r.flops.global_basis.gram;
    let fitted = (r.sample_rows - r.sample_rows / 5) as f64;
    assert!(
        gram <= fitted * (reached * reached) as f64 * 1.01 && gram > 0.0,
        "Gram flops {gram:.3e} for {fitted} fitted rows on {reached} of {l} lights"
    );
    meets_tolerance_exactly(&src, &m, &r);
    Ok(())
}

/// The model meets ε = 0.05 against the raw rows, with the error the report gives.
fn meets_tolerance_exactly(src: &DenseSource, m: &compress::Model, r: &compress::CompressReport) {
    let e = common::measured_error(src, m);
    assert!(e <= 0.05 * (1.0 + 1e-6), "error {e}");
    assert!(
        (e - r.rel_error).abs() <= 1e-6,
        "{e} against {}",
        r.rel_error
    );
}

/// The rows the global basis sampled are kept and served to the pass over the tiles, and so
/// are the unsampled rows the μ estimate's patches traced, so the source (the bake, in the
/// app) traces every active row exactly once. The patches (32 × 32 on a 48 × 48 image)
/// overlap, and a source that takes 20 ms per call holds each centre's fetch long enough for
/// another centre to ask for the same rows meanwhile: they must still be traced once (they
/// were twice, now and then, before the μ estimate fetched its patches' rows up front).
#[test]
fn every_row_is_fetched_once() -> anyhow::Result<()> {
    let src = common::structured(48, 48, 4, 40.0);
    for (sample_rows, mu_centres, method) in [
        (512, 0, Method::Blocks(8)),
        (4096, 0, Method::Blocks(8)),
        (512, 4, Method::Adaptive),
        (512, 4, Method::Global),
    ] {
        let counting = common::Counting {
            delay: std::time::Duration::from_millis(20),
            ..common::Counting::new(&src)
        };
        let s = CompressSettings {
            mu_centres,
            method,
            ..settings(sample_rows, f64::INFINITY)
        };
        let (m, r) = compress(&counting, &s, &|_| {})?;
        assert_eq!(r.sample_rows, sample_rows.min(48 * 48));
        let fetched = counting.fetched.into_inner().unwrap();
        for (p, &k) in fetched.iter().enumerate() {
            let want = u32::from(src.active(p));
            assert_eq!(
                k, want,
                "pixel {p} fetched {k} times (sample {sample_rows}, {mu_centres} μ centres, {method})"
            );
        }
        assert!(common::measured_error(&src, &m) <= 0.05 * (1.0 + 1e-6));
    }
    Ok(())
}

/// A light that only a few unsampled rows reach has a zero row in V_g, so their energy there
/// is lost by the global projection: the exact accounting of the pass over every row still
/// reports the true error, and the tolerance holds (the pipeline grows the sample when the
/// loss leaves the blocks no budget).
#[test]
fn energy_in_lights_the_sample_missed_is_accounted_exactly() -> anyhow::Result<()> {
    let mut src = common::structured(32, 32, 4, 40.0);
    let l = src.lights;
    // One light no row reaches, then lit brightly in a few rows only.
    let dark = l - 1;
    for row in src.t.chunks_exact_mut(l) {
        row[dark] = 0.0;
    }
    let peak = src.t.iter().fold(0.0f32, |m, &x| m.max(x.abs()));
    for (k, p) in [3usize, 517, 1000].into_iter().enumerate() {
        src.t[p * l + dark] = peak * (0.5 + k as f32);
    }
    for sample_rows in [64, 256] {
        let (m, r) = compress(&src, &settings(sample_rows, f64::INFINITY), &|_| {})?;
        eprintln!(
            "sample {sample_rows}: fitted {} rows, error {:.5}",
            r.sample_rows, r.rel_error
        );
        meets_tolerance_exactly(&src, &m, &r);
    }
    Ok(())
}

/// The light Gram's f32 products are scaled per batch by a power of two: the same transport
/// scaled to 10⁻²⁵ (whose f32 products would underflow to zero) and to 10³⁰ (they would
/// overflow) compresses to the same N and cost as at unit scale, with the reported error exact.
#[test]
fn the_f32_gram_is_scale_free() -> anyhow::Result<()> {
    let base = common::structured(32, 32, 4, 40.0);
    let max = base.t.iter().fold(0.0f32, |m, &x| m.max(x.abs()));
    let mut models = Vec::new();
    for target in [1.0f32, 1e-25, 1e30] {
        // A power-of-two factor: the scaled entries are exact.
        let factor = 2f32.powi((target / max).log2().round() as i32);
        let src = DenseSource {
            t: base.t.iter().map(|&x| x * factor).collect(),
            ..base.clone()
        };
        let (m, r) = compress(&src, &settings(4096, f64::INFINITY), &|_| {})?;
        meets_tolerance_exactly(&src, &m, &r);
        models.push((target, m.n_global, m.cost_total()));
    }
    let (n1, c1) = (models[0].1, models[0].2);
    for &(target, n, c) in &models[1..] {
        assert_eq!((n, c), (n1, c1), "scale {target:e}");
    }
    Ok(())
}
