//! The adaptive methods against the paper's baselines on a structured synthetic matrix.

mod common;

use common::mixed;
use compress::{CompressSettings, Method, compress};

fn cost(
    src: &compress::DenseSource,
    method: Method,
) -> anyhow::Result<(f64, compress::CompressReport)> {
    let settings = CompressSettings {
        method,
        tile: 64,
        ..Default::default()
    };
    let (model, report) = compress(src, &settings, &|_| {})?;
    assert!(report.rel_error <= 0.05);
    Ok((model.cost_per_pixel(), report))
}

#[test]
fn adaptive_beats_the_best_fixed_block_and_cpca() -> anyhow::Result<()> {
    let src = mixed(64, 64, 8, 60.0);
    let (adaptive, rep) = cost(&src, Method::Adaptive)?;
    let (binary, _) = cost(&src, Method::CpcaAdaptive)?;
    eprintln!(
        "adaptive {adaptive:.2} binary cpca {binary:.2} N {} est {:?}",
        rep.n_global, rep.estimate
    );
    let mut best_fixed = (f64::INFINITY, 0);
    for b in [2, 4, 8, 16, 32, 64] {
        let (c, _) = cost(&src, Method::Blocks(b))?;
        eprintln!("blocks:{b} {c:.2}");
        if c < best_fixed.0 {
            best_fixed = (c, b);
        }
    }
    let mut best_cpca = (f64::INFINITY, 0);
    for k in [4, 8, 16, 32, 64, 128] {
        let (c, _) = cost(&src, Method::Cpca(k))?;
        eprintln!("cpca:{k} {c:.2}");
        if c < best_cpca.0 {
            best_cpca = (c, k);
        }
    }
    eprintln!("best fixed {best_fixed:?} best cpca {best_cpca:?}");
    assert!(adaptive < rep.n_global as f64);
    // §5.1: the predicted optimal block side √p* is within a factor 2 of the best fixed side
    // (the sweep has only powers of two, so the area ratio reaches 4 between two sizes).
    let p_star = rep
        .estimate
        .p_star
        .ok_or_else(|| anyhow::anyhow!("no p* estimate"))?;
    let b_best = best_fixed.1 as f64;
    eprintln!("√p* {:.1} vs best fixed side {b_best}", p_star.sqrt());
    assert!(
        p_star.sqrt() >= b_best / 2.0 && p_star.sqrt() <= 2.0 * b_best,
        "p* {p_star} vs best side {b_best}"
    );
    assert!(
        adaptive <= best_fixed.0,
        "adaptive {adaptive} > best fixed {best_fixed:?}"
    );
    // The paper (§5.2) finds its adaptive CPCA near the minimum of the K sweep.
    let best_adaptive = adaptive.min(binary);
    assert!(
        best_adaptive <= best_cpca.0 * 1.05,
        "adaptive {best_adaptive} > 1.05 × best CPCA {best_cpca:?}"
    );
    Ok(())
}
