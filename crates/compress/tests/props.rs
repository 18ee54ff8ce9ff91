//! Property: random low-rank-plus-noise matrices meet the bound, with orthonormal U.

mod common;

use compress::{CompressSettings, DenseSource, Method, compress};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

fn low_rank(w: usize, h: usize, r: usize, rank: usize, noise: f64, seed: u64) -> DenseSource {
    let l = 6 * r * r;
    let mut rng = Pcg64::seed_from_u64(seed);
    let a: Vec<f64> = (0..w * h * rank)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let b: Vec<f64> = (0..rank * l).map(|_| rng.random_range(-1.0..1.0)).collect();
    let t = (0..w * h * l)
        .map(|i| {
            let (p, j) = (i / l, i % l);
            let s: f64 = (0..rank).map(|k| a[p * rank + k] * b[k * l + j]).sum();
            (s + noise * rng.random_range(-1.0..1.0)) as f32
        })
        .collect();
    DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask: Vec::new(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
    #[test]
    fn bound_holds_and_u_is_orthonormal(
        w in 2usize..14, h in 2usize..14, r in 1usize..4, rank in 1usize..8,
        noise in 0.0f64..0.05, tol in 0.01f64..0.4, seed in 0u64..1000, m in 0usize..5,
    ) {
        let src = low_rank(w, h, r, rank, noise, seed);
        let method = [Method::Adaptive, Method::Global, Method::Blocks(4), Method::Cpca(3), Method::CpcaAdaptive][m];
        let s = CompressSettings { tolerance: tol, method, tile: 8, seed, ..Default::default() };
        let (model, report) = compress(&src, &s, &|_| {}).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let e = common::measured_error(&src, &model);
        prop_assert!(e <= tol * (1.0 + 1e-5) + 1e-6, "measured {} > {}", e, tol);
        prop_assert!((e - report.rel_error).abs() <= 1e-5 * tol + 1e-6);
        prop_assert!(common::orthonormality_defect(&model) < 1e-6);
    }
}
