//! Compression time split (global basis, projection, block factorisations) and the cost of
//! every method on a procedural scene with real structure: a ground plane under a cubemap,
//! Lambert plus a Phong lobe on the left half, cast shadows of three floating spheres, and a
//! masked-out corner. Also the Gram-versus-SVD choice per block shape.
//!
//! `cargo bench -p compress --bench compress` (env: `RES` = 256, `CUBE` = 32,
//! `METHODS` = "adaptive,blocks:8,blocks:16,global,cpca-adaptive,cpca:64", `TOL` = 0.05,
//! `FACTOR_PATHS` = 0 skips the per-shape factor timing).

use std::time::Instant;

use compress::factor::{FactorPath, factor};
#[path = "common/plane.rs"]
mod plane;

use compress::{CompressReport, CompressSettings, Method, TransportSource, compress};
use faer::Mat;
use plane::Plane;

/// GFLOP/s of one 2048 × 2048 × 2048 f64 faer matmul on the global thread pool (best of 3):
/// what the dense products of the compression could reach at best on this machine.
fn matmul_roofline() -> f64 {
    use faer::{Accum, Mat, Par};
    let n = 2048;
    let a = Mat::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 13) % 17) as f64 - 8.0);
    let b = Mat::<f64>::from_fn(n, n, |i, j| ((i * 5 + j * 3) % 11) as f64 - 5.0);
    let mut c = Mat::<f64>::zeros(n, n);
    let par = Par::rayon(rayon::current_num_threads());
    (0..3)
        .map(|_| {
            let t0 = Instant::now();
            faer::linalg::matmul::matmul(
                c.as_mut(),
                Accum::Replace,
                a.as_ref(),
                b.as_ref(),
                1.0,
                par,
            );
            2.0 * (n as f64).powi(3) / t0.elapsed().as_secs_f64() * 1e-9
        })
        .fold(0.0, f64::max)
}

fn env(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes `--bench`; nothing else is parsed.
    let res: usize = env("RES", "256").parse()?;
    let cube: usize = env("CUBE", "32").parse()?;
    let tol: f64 = env("TOL", "0.05").parse()?;
    let methods = env(
        "METHODS",
        "adaptive,blocks:8,blocks:16,global,cpca-adaptive,cpca:64",
    );
    let src = Plane::new(res, cube);
    println!(
        "scene: plane + 3 sphere shadows, {res}×{res}, R = {cube} (l = {}), ε = {tol}, {} threads",
        src.lights(),
        rayon::current_num_threads()
    );
    row_generation(&src, res)?;
    let roof = matmul_roofline();
    println!(
        "f64 roofline: a 2048³ faer matmul on every thread runs at {roof:.1} GFLOP/s (best of 3)"
    );
    print_header();
    for m in methods.split(',') {
        method_row(&src, m, tol, roof)?;
    }
    if env("FACTOR_PATHS", "1") != "0" {
        factor_paths()?;
    }
    Ok(())
}

/// Times generating every active row of the `res × res` image, the "bake" of this procedural
/// source.
fn row_generation(src: &Plane, res: usize) -> anyhow::Result<()> {
    let all: Vec<u32> = (0..(res * res) as u32)
        .filter(|&p| src.active(p as usize))
        .collect();
    let t0 = Instant::now();
    let mut buf = vec![0.0f32; 1024 * src.lights()];
    for chunk in all.chunks(1024) {
        src.rows(chunk, &mut buf[..chunk.len() * src.lights()])
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    println!(
        "row generation for all {} active pixels: {:.2} s",
        all.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The column heads of [`method_row`]'s lines.
fn print_header() {
    println!(
        "{:<14} {:>4} {:>6} {:>8} {:>8} {:>8} {:>9} | {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} s",
        "method",
        "N",
        "blocks",
        "cost/px",
        "N-term",
        "p-term",
        "rel.err",
        "basis",
        "mu",
        "tiles",
        "rows",
        "proj",
        "blocks",
        "total"
    );
}

/// Compresses `src` with method `m` at tolerance `tol` and prints its line; for the adaptive
/// method also the global basis's split and the achieved rates against `roof` GFLOP/s.
fn method_row(src: &Plane, m: &str, tol: f64, roof: f64) -> anyhow::Result<()> {
    let method: Method = m.parse()?;
    let s = CompressSettings {
        method,
        tolerance: tol,
        ..Default::default()
    };
    let (_, r) = compress(src, &s, &|_| {})?;
    let p = r.active_pixels as f64;
    println!(
        "{:<14} {:>4} {:>6} {:>8.2} {:>8.2} {:>8.2} {:>9.6} | {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2}{}",
        m,
        r.n_global,
        r.blocks,
        r.cost_per_pixel,
        r.cost_global_term as f64 / p,
        r.cost_pixel_term as f64 / p,
        r.rel_error,
        r.seconds.global_basis,
        r.seconds.mu_estimate,
        r.seconds.tiles,
        r.seconds.rows,
        r.seconds.projection,
        r.seconds.blocks + r.seconds.clustering,
        r.seconds.total,
        if r.second_pass { "  (second pass)" } else { "" }
    );
    if method == Method::Adaptive {
        adaptive_details(&r, roof);
    }
    Ok(())
}

/// The adaptive method's global basis split, achieved rates and μ estimate.
fn adaptive_details(r: &CompressReport, roof: f64) {
    let b = &r.seconds.global_basis_split;
    println!(
        "  global basis: rows {:.2} s, Gram {:.2} s, Ritz {:.2} s, choosing N {:.2} s; sample {} rows",
        b.rows, b.gram, b.eigen, b.choose, r.sample_rows
    );
    let f = &r.flops;
    let rate = |flops: f64, secs: f64| flops / secs.max(1e-9) * 1e-9;
    let (g, e, pr) = (
        rate(f.global_basis.gram, b.gram),
        rate(f.global_basis.eigen, b.eigen),
        // Thread-summed seconds: the rate per thread, times the threads.
        rate(f.projection, r.seconds.projection) * rayon::current_num_threads() as f64,
    );
    println!(
        "  achieved f64 rate against the {roof:.1} GFLOP/s of one large faer matmul: \
         Gram {:.0} GFLOP in {:.2} s = {g:.1} GFLOP/s ({:.0} %), Ritz {:.0} GFLOP = \
         {e:.1} GFLOP/s ({:.0} %), projection {:.0} GFLOP = {pr:.1} GFLOP/s ({:.0} %, \
         if every thread projected all the time)",
        f.global_basis.gram * 1e-9,
        b.gram,
        100.0 * g / roof,
        f.global_basis.eigen * 1e-9,
        100.0 * e / roof,
        f.projection * 1e-9,
        100.0 * pr / roof,
    );
    println!(
        "  estimate: slope {:?} μ {:?} p_opt {:?}, p* {:?} (r=4), p* {:?} and {:?} clusters (r=2); measured μ {:?}; N by sample {:?}",
        r.estimate.slope,
        r.estimate.mu,
        r.estimate.p_opt,
        r.estimate.p_star,
        r.estimate.p_star_binary,
        r.estimate.predicted_clusters,
        r.mu_measured,
        r.n_by_sample
    );
}

/// Gram/eigen versus thin SVD per block shape (p × N), both in f64.
fn factor_paths() -> anyhow::Result<()> {
    println!("\nfactor path per block shape (ms per block, max |σ_gram − σ_svd| / σ_max):");
    let n = 200;
    for p in [4usize, 16, 64, 200, 256, 1024, 4096] {
        let x = Mat::from_fn(p, n, |i, j| {
            (((i * 31 + j * 17) % 97) as f64 / 97.0).powi(3) + if i == j { 1.0 } else { 0.0 }
        });
        let reps = (20_000 / p).clamp(1, 200);
        let time = |path| -> anyhow::Result<(f64, Vec<f64>)> {
            let t = Instant::now();
            let mut s = Vec::new();
            for _ in 0..reps {
                s = factor(x.as_ref(), path)?.sigma;
            }
            Ok((t.elapsed().as_secs_f64() * 1e3 / reps as f64, s))
        };
        if p > 4 * n {
            // The Gram route's p³ eigen decomposition is hopeless here (tens of seconds).
            let (ts, _) = time(FactorPath::Svd)?;
            println!("  p {p:>5} × N {n}: gram        —     svd {ts:>9.3} ms  (auto: svd)");
            continue;
        }
        let (tg, sg) = time(FactorPath::Gram)?;
        let (ts, ss) = time(FactorPath::Svd)?;
        let gap = sg
            .iter()
            .zip(&ss)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
            / ss[0];
        let auto = if p <= n { "gram" } else { "svd" };
        println!(
            "  p {p:>5} × N {n}: gram {tg:>9.3} ms  svd {ts:>9.3} ms  gap {gap:.1e}  (auto: {auto})"
        );
    }
    Ok(())
}
