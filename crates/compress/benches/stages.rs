//! The compression's stages, one criterion benchmark per stage timer of [`CompressReport`]:
//! each iteration compresses the procedural plane (`common/plane.rs`) and counts only that
//! stage's time, so that two builds (or two settings) compare stage by stage. These are the
//! figures that decide whether a second code path for a stage earns its keep (≥ 1.25×).
//!
//! `cargo bench -p compress --bench stages [-- FILTER]` (env: `RES` = 128, `CUBE` = 16).
//! Thread-summed timers (`projection`, `blocks`) are divided by the pool's thread count.

#[path = "common/plane.rs"]
mod plane;

use std::time::Duration;

use compress::{CompressReport, CompressSettings, Method, compress};
use criterion::{Criterion, SamplingMode, criterion_group, criterion_main};
use plane::Plane;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A stage's seconds in a report.
type Stage = fn(&CompressReport) -> f64;

/// One benchmark per stage of `stages`, compressing `source` with `settings`.
fn bench_stages(
    c: &mut Criterion,
    group: &str,
    source: &Plane,
    settings: &CompressSettings,
    stages: &[(&str, Stage)],
) {
    let (_, r) = compress(source, settings, &|_| {}).expect("the plane compresses");
    eprintln!(
        "{group}: N {}, {} blocks, {:.3} multiply-adds per pixel, rel. error {:.5}",
        r.n_global, r.blocks, r.cost_per_pixel, r.rel_error
    );
    let mut g = c.benchmark_group(group);
    g.sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_millis(1));
    for &(name, stage) in stages {
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                (0..iters)
                    .map(|_| {
                        let (_, r) = compress(source, settings, &|_| {}).expect("compress");
                        Duration::from_secs_f64(stage(&r))
                    })
                    .sum()
            })
        });
    }
    g.finish();
}

fn threads() -> f64 {
    rayon::current_num_threads() as f64
}

/// The adaptive method at the default tolerance, and at one whose global basis needs the f64
/// operator (`1 − energy < 10⁻⁴`).
fn adaptive(c: &mut Criterion) {
    let src = Plane::new(env("RES", 128), env("CUBE", 16));
    let stages: [(&str, Stage); 8] = [
        ("basis_gram", |r| r.seconds.global_basis_split.gram),
        ("basis_eigen", |r| r.seconds.global_basis_split.eigen),
        ("basis_choose", |r| r.seconds.global_basis_split.choose),
        ("mu_estimate", |r| r.seconds.mu_estimate),
        ("tiles", |r| r.seconds.tiles),
        ("projection", |r| r.seconds.projection / threads()),
        ("blocks", |r| r.seconds.blocks / threads()),
        ("total", |r| r.seconds.total),
    ];
    for (group, tolerance) in [("adaptive", 0.05), ("adaptive_tight", 0.01)] {
        let settings = CompressSettings {
            tolerance,
            ..Default::default()
        };
        bench_stages(c, group, &src, &settings, &stages);
    }
}

/// Global PCA and clustered PCA, whose pass projects every row in f64.
fn clustered(c: &mut Criterion) {
    let src = Plane::new(env("RES", 128), env("CUBE", 16));
    let stages: [(&str, Stage); 3] = [
        ("projection", |r| r.seconds.projection / threads()),
        ("clustering", |r| r.seconds.clustering),
        ("total", |r| r.seconds.total),
    ];
    for (group, method) in [("global", Method::Global), ("cpca", Method::Cpca(32))] {
        let settings = CompressSettings {
            method,
            ..Default::default()
        };
        bench_stages(c, group, &src, &settings, &stages);
    }
}

criterion_group!(benches, adaptive, clustered);
criterion_main!(benches);
