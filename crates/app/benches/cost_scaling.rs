//! Cost scaling with resolution (docs/design.md §8, paper §4.4, Fig. 9c):
//! the default scene baked at 64², 128², 256² (R = 8), compressed adaptively and with 8×8 blocks
//! at ε = 0.05; prints the measured trace and compression times beside the model cost, its
//! growth per doubling of the image side, and the predicted (2μ)² with the binary μ estimated
//! at the smaller size.
//!
//! `cargo bench -p relight --bench cost_scaling` (a custom main: one timed trace per size, the
//! compression timed as the median of three); `-- --res 64,128,256,512` picks the sides.

use std::time::Instant;

mod common;

use compress::{CompressSettings, Method};

/// Compresses, retrying once with another seed when a factorisation does not converge (it
/// depends on the random sample).
fn compress(
    dense: &compress::DenseSource,
    cs: &CompressSettings,
) -> anyhow::Result<compress::CompressReport> {
    match compress::compress(dense, cs, &|_| {}) {
        Err(compress::CompressError::Factorization { .. }) => {
            let retry = CompressSettings {
                seed: cs.seed.wrapping_add(1),
                ..cs.clone()
            };
            Ok(compress::compress(dense, &retry, &|_| {})?.1)
        }
        r => Ok(r?.1),
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    // `cargo test --benches` runs this with `--bench` absent: keep that run to one small size.
    let full = args.iter().any(|a| a == "--bench");
    let sizes = match common::list(&args, "--res", "64,128,256,512")? {
        Some(sizes) => sizes,
        None if full => vec![64, 128, 256],
        None => vec![32],
    };
    println!(
        "{:>5} {:>7} {:>9} | {:>10} {:>9} {:>10} {:>8} {:>5} {:>6} {:>6} | {:>10} {:>10}",
        "res",
        "active",
        "trace s",
        "method",
        "compress",
        "cost",
        "cost/px",
        "N",
        "blocks",
        "μ",
        "×measured",
        "(2μ)²"
    );
    // Per method: the previous size's side, total cost and binary μ.
    let mut prev: [Option<(u32, u64, Option<f64>)>; 2] = [None, None];
    for &res in &sizes {
        let settings = bake::BakeSettings {
            width: res,
            height: res,
            cube: 8,
            ..Default::default()
        };
        let (dense, _, trace_s) = common::trace(&settings)?;
        let active = dense.mask.iter().filter(|&&m| m).count();
        for (i, method) in [Method::Adaptive, Method::Blocks(8)]
            .into_iter()
            .enumerate()
        {
            let cs = CompressSettings {
                tolerance: 0.05,
                method,
                ..Default::default()
            };
            let mut times = Vec::new();
            let mut report = None;
            for _ in 0..3 {
                let t = Instant::now();
                let r = compress(&dense, &cs)?;
                times.push(t.elapsed().as_secs_f64());
                report = Some(r);
            }
            times.sort_by(f64::total_cmp);
            let r = report.expect("three runs");
            let mu = r.estimate.mu_binary;
            let (measured, predicted) = match prev[i] {
                Some((pres, pcost, pmu)) => (
                    format!("{:.2}", r.cost_total as f64 / pcost as f64),
                    pmu.map_or("?".into(), |m| {
                        let doublings = (res as f64 / pres as f64).log2();
                        format!("{:.2}", (4.0 * m * m).powf(doublings))
                    }),
                ),
                None => ("-".into(), "-".into()),
            };
            println!(
                "{res:>5} {active:>7} {trace_s:>9.3} | {:>10} {:>8.3}s {:>10} {:>8.1} {:>5} {:>6} {:>6} | {measured:>10} {predicted:>10}",
                method.to_string(),
                times[1],
                r.cost_total,
                r.cost_per_pixel,
                r.n_global,
                r.blocks,
                mu.map_or("?".into(), |m| format!("{m:.3}")),
            );
            prev[i] = Some((res, r.cost_total, mu));
        }
    }
    Ok(())
}
