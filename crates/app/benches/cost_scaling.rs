//! Cost scaling with resolution (DESIGN "cargo bench for cost scaling", paper §4.3, Fig. 9c):
//! the default scene baked at 32², 64², 128² (R = 8), compressed adaptively and with 8×8 blocks
//! at ε = 0.05; prints the measured trace and compression times beside the model cost and its
//! growth per doubling of the image side (the paper predicts (2μ)² < 4).
//!
//! `cargo bench -p relight --bench cost_scaling` (a custom main: one timed run per point, the
//! compression timed as the median of three).

use std::time::Instant;

use compress::{CompressSettings, Method};

fn trace(res: u32) -> anyhow::Result<(compress::DenseSource, f64)> {
    let scene = bake::default_scene();
    let settings = bake::BakeSettings {
        width: res,
        height: res,
        cube: 8,
        ..Default::default()
    };
    let t = Instant::now();
    let baker = bake::Baker::new(&scene, &settings)?;
    let g = baker.gbuffer();
    let (pixels, lights) = ((res * res) as usize, baker.cubemap().lights());
    let mut rows = vec![0f32; pixels * lights];
    let all: Vec<u32> = (0..pixels as u32).collect();
    for (chunk, out) in all.chunks(1024).zip(rows.chunks_mut(1024 * lights)) {
        baker.rows(chunk, out)?;
    }
    let dense = compress::DenseSource {
        width: res as usize,
        height: res as usize,
        lights,
        t: rows,
        mask: g.mask.iter().map(|&m| m != 0).collect(),
    };
    Ok((dense, t.elapsed().as_secs_f64()))
}

fn main() -> anyhow::Result<()> {
    // `cargo test --benches` runs this with `--bench` absent: keep that run to one size.
    let full = std::env::args().any(|a| a == "--bench");
    let sizes: &[u32] = if full { &[32, 64, 128] } else { &[32] };
    println!(
        "{:>5} {:>7} {:>9} | {:>14} {:>9} {:>10} {:>8} {:>6} {:>6} {:>9}",
        "res",
        "active",
        "trace s",
        "method",
        "compress",
        "cost",
        "cost/px",
        "N",
        "blocks",
        "×/doubling"
    );
    let mut prev: [Option<u64>; 2] = [None, None];
    for &res in sizes {
        let (dense, trace_s) = trace(res)?;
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
                let (_, r) = compress::compress(&dense, &cs, &|_| {})?;
                times.push(t.elapsed().as_secs_f64());
                report = Some(r);
            }
            times.sort_by(f64::total_cmp);
            let r = report.expect("three runs");
            let ratio = prev[i].map_or("-".to_string(), |p| {
                format!("{:.2}", r.cost_total as f64 / p as f64)
            });
            let mu = r
                .estimate
                .mu_binary
                .map_or(String::new(), |m| format!(" (2μ)² = {:.2}", 4.0 * m * m));
            println!(
                "{res:>5} {active:>7} {trace_s:>9.3} | {:>14} {:>8.3}s {:>10} {:>8.1} {:>6} {:>6} {:>9}{mu}",
                method.to_string(),
                times[1],
                r.cost_total,
                r.cost_per_pixel,
                r.n_global,
                r.blocks,
                ratio
            );
            prev[i] = Some(r.cost_total);
        }
    }
    Ok(())
}
