//! The compression's stages, one criterion benchmark per stage timer of [`CompressReport`]:
//! each iteration compresses the procedural plane (`common/plane.rs`) and counts only that
//! stage's time, so that two builds (or two settings) compare stage by stage. These are the
//! figures that decide whether a second code path for a stage earns its keep (≥ 1.25×). After
//! each benchmark the medians of every stage over the same compressions are printed too.
//!
//! `cargo bench -p compress --bench stages [-- FILTER]` (env: `RES` = 128, `CUBE` = 16).
//! Thread-summed timers (`projection`, `blocks`) are divided by the pool's thread count.

#[path = "common/plane.rs"]
mod plane;

use std::sync::Mutex;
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

fn threads() -> f64 {
    rayon::current_num_threads() as f64
}

/// Every stage timer of the report, by name.
const STAGES: [(&str, Stage); 10] = [
    ("basis_gram", |r| r.seconds.global_basis_split.gram),
    ("basis_eigen", |r| r.seconds.global_basis_split.eigen),
    ("basis_choose", |r| r.seconds.global_basis_split.choose),
    ("mu_estimate", |r| r.seconds.mu_estimate),
    ("tiles", |r| r.seconds.tiles),
    ("projection", |r| r.seconds.projection / threads()),
    ("blocks", |r| r.seconds.blocks / threads()),
    ("clustering", |r| r.seconds.clustering),
    ("finalize", |r| r.seconds.finalize),
    ("total", |r| r.seconds.total),
];

/// The median of `v`.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One benchmark per stage of `stages`, compressing `source` with `settings`; prints the
/// model's cost and every stage's median over the compressions of each benchmark.
fn bench_stages(
    c: &mut Criterion,
    group: &str,
    source: &Plane,
    settings: &CompressSettings,
    stages: &[&str],
) {
    let mut g = c.benchmark_group(group);
    g.sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_millis(1));
    for &(name, stage) in STAGES.iter().filter(|(n, _)| stages.contains(n)) {
        let runs: Mutex<Vec<CompressReport>> = Mutex::new(Vec::new());
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                (0..iters)
                    .map(|_| {
                        let (_, r) = compress(source, settings, &|_| {}).expect("compress");
                        let t = stage(&r);
                        runs.lock().expect("runs").push(r);
                        Duration::from_secs_f64(t)
                    })
                    .sum()
            })
        });
        let runs = runs.into_inner().expect("runs");
        if let Some(r) = runs.first() {
            let medians: Vec<String> = STAGES
                .iter()
                .map(|(n, s)| {
                    let mut v: Vec<f64> = runs.iter().map(s).collect();
                    format!("{n} {:.3}", median(&mut v))
                })
                .collect();
            eprintln!(
                "{group}/{name}: N {}, {} blocks, {:.3} multiply-adds per pixel, rel. error {:.5}; \
                 medians over {} runs (s): {}",
                r.n_global,
                r.blocks,
                r.cost_per_pixel,
                r.rel_error,
                runs.len(),
                medians.join(", ")
            );
        }
    }
    g.finish();
}

/// The adaptive method at the default tolerance, and at one whose global basis needs the f64
/// operator (`1 − energy < 10⁻⁴`).
fn adaptive(c: &mut Criterion) {
    let src = Plane::new(env("RES", 128), env("CUBE", 16));
    let stages = [
        "basis_gram",
        "basis_eigen",
        "basis_choose",
        "mu_estimate",
        "tiles",
        "projection",
        "blocks",
        "total",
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
    let stages = ["projection", "clustering", "total"];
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
