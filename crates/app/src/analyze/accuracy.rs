//! The headline analysis: relit-image error against frame time and against model cost over a
//! sweep of tolerances × methods, with the Pareto fronts.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use compress::Method;
use serde_json::{Value, json};

use super::compression::compress_model;
use super::figure::{Figures, f, save};
use super::plot::{Kind, Plot, Series};
use super::{AnalyzeArgs, Lighting, Scene};

/// Indices on the Pareto front of (cost, error) pairs: sorted by cost, each strictly more
/// accurate than every cheaper point.
pub(crate) fn pareto(points: &[(f64, f64)]) -> Vec<bool> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        points[a]
            .0
            .total_cmp(&points[b].0)
            .then(points[a].1.total_cmp(&points[b].1))
    });
    let mut front = vec![false; points.len()];
    let mut best = f64::INFINITY;
    for i in order {
        if points[i].1 < best {
            front[i] = true;
            best = points[i].1;
        }
    }
    front
}

/// What frames are timed on.
enum Timer {
    Gpu(Box<render::Gpu>),
    Cpu,
}

impl Timer {
    /// The GPU unless `--cpu` or no adapter is found, then the f64 CPU twin.
    fn new(args: &AnalyzeArgs, say: &dyn Fn(String)) -> Self {
        if args.cpu {
            return Timer::Cpu;
        }
        match render::Gpu::new_headless() {
            Ok(g) => Timer::Gpu(Box::new(g)),
            Err(e) => {
                say(format!("no GPU adapter ({e}): timing the CPU twin instead"));
                Timer::Cpu
            }
        }
    }

    /// The CSV's `timer` column.
    fn name(&self) -> String {
        match self {
            Timer::Gpu(g) => format!("gpu:{}", g.adapter_info.name.replace(',', " ")),
            Timer::Cpu => "cpu".to_string(),
        }
    }
}

/// The uncompressed image of one lighting condition.
struct Reference {
    /// `a ⊙ (T L)` per pixel (zero where inactive).
    image: Vec<[f64; 3]>,
    peak: f64,
}

fn reference(sc: &Scene, l: &Lighting) -> Reference {
    let cube = bake::Cubemap::new(sc.settings.cube);
    let light = l
        .env
        .project(&cube, render::rotation(l.yaw_deg as f64, 0.0, 0.0));
    let d = &sc.dense;
    let mut image = vec![[0.0; 3]; d.width * d.height];
    let mut peak = 0.0f64;
    for (x, row) in d.t.chunks_exact(d.lights).enumerate() {
        if !d.mask[x] {
            continue;
        }
        let mut b = [0.0f64; 3];
        for (tj, lj) in row.iter().zip(&light) {
            for c in 0..3 {
                b[c] += *tj as f64 * lj[c];
            }
        }
        for c in 0..3 {
            image[x][c] = sc.albedo[x][c] as f64 * b[c];
            peak = peak.max(image[x][c]);
        }
    }
    Reference { image, peak }
}

/// (relative RMS, PSNR dB) of `img` against the reference over active pixels.
fn image_error(mask: &[bool], img: &[[f64; 3]], r: &Reference) -> (f64, f64) {
    let (mut num, mut den, mut count) = (0.0f64, 0.0f64, 0usize);
    for x in 0..img.len() {
        if !mask[x] {
            continue;
        }
        for c in 0..3 {
            num += (img[x][c] - r.image[x][c]).powi(2);
            den += r.image[x][c].powi(2);
            count += 1;
        }
    }
    let rel = (num / den.max(f64::MIN_POSITIVE)).sqrt();
    let mse = num / count.max(1) as f64;
    let psnr = 10.0 * (r.peak * r.peak / mse.max(f64::MIN_POSITIVE)).log10();
    (rel, psnr)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn frame_params(l: &Lighting) -> render::FrameParams {
    render::FrameParams {
        yaw_deg: l.yaw_deg,
        ..Default::default()
    }
}

/// Summed (relative RMS, PSNR) over the lighting conditions, relit on the GPU, and `frames`
/// timed frames (ms) of the last condition.
fn relight_gpu(
    gpu: &render::Gpu,
    model: &compress::Model,
    mask: &[bool],
    lighting: &[Lighting],
    refs: &[Reference],
    frames: usize,
) -> anyhow::Result<(f64, f64, Vec<f64>)> {
    let (mut rel, mut psnr) = (0.0, 0.0);
    let (d, q) = (&gpu.device, &gpu.queue);
    let mut rl = render::Relighter::new(d, q, model, &lighting[0].env)?;
    for (i, (l, r)) in lighting.iter().zip(refs).enumerate() {
        if i > 0 && l.name.split('@').next() != lighting[i - 1].name.split('@').next() {
            rl.set_environment(d, q, &l.env)?;
        }
        rl.render(d, q, &frame_params(l))?;
        let img = rl.read_linear(d, q)?;
        let img: Vec<[f64; 3]> = img
            .rgb
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
            .collect();
        let (a, b) = image_error(mask, &img, r);
        rel += a;
        psnr += b;
    }
    let last = frame_params(&lighting[lighting.len() - 1]);
    let mut times = Vec::new();
    let cpu_adapter = gpu.adapter_info.device_type == eframe::wgpu::DeviceType::Cpu;
    for _ in 0..frames {
        // A whole frame each time: a repeated one would only re-run the output copy.
        rl.invalidate();
        times.push(rl.render(d, q, &last)?.frame_ms(cpu_adapter));
    }
    Ok((rel, psnr, times))
}

/// The same with the f64 CPU twin, one timed frame per condition.
fn relight_cpu(
    model: &compress::Model,
    mask: &[bool],
    lighting: &[Lighting],
    refs: &[Reference],
) -> anyhow::Result<(f64, f64, Vec<f64>)> {
    let (mut rel, mut psnr) = (0.0, 0.0);
    let mut times = Vec::new();
    for (l, r) in lighting.iter().zip(refs) {
        let t = Instant::now();
        let img = render::cpu::render(model, &l.env, &frame_params(l))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        let (a, b) = image_error(mask, &img, r);
        rel += a;
        psnr += b;
    }
    Ok((rel, psnr, times))
}

/// Mean (relative RMS, PSNR) over the lighting conditions, and the median and fastest frame
/// times (ms).
fn evaluate(
    model: &compress::Model,
    mask: &[bool],
    lighting: &[Lighting],
    refs: &[Reference],
    timer: &Timer,
    frames: usize,
) -> anyhow::Result<(f64, f64, f64, f64)> {
    let (rel, psnr, ms) = match timer {
        Timer::Gpu(gpu) => relight_gpu(gpu, model, mask, lighting, refs, frames)?,
        Timer::Cpu => relight_cpu(model, mask, lighting, refs)?,
    };
    let k = lighting.len().max(1) as f64;
    let fastest = ms.iter().copied().fold(f64::INFINITY, f64::min);
    Ok((rel / k, psnr / k, median(ms), fastest))
}

/// One compression of the sweep, relit and timed.
struct AccPoint {
    method: String,
    tolerance: f64,
    rel_t: f64,
    rel_rms: f64,
    psnr: f64,
    ms: f64,
    ms_min: f64,
    cost: f64,
    blocks: usize,
    n_global: usize,
}

fn methods(quick: bool, active: usize) -> Vec<Method> {
    let k = |p: usize| (active / p).max(2);
    if quick {
        return vec![
            Method::Global,
            Method::Blocks(8),
            Method::Cpca(k(64)),
            Method::Adaptive,
        ];
    }
    let mut m = vec![
        Method::Global,
        Method::Blocks(4),
        Method::Blocks(8),
        Method::Blocks(16),
    ];
    for p in [512, 128, 32] {
        let c = Method::Cpca(k(p));
        if !m.contains(&c) {
            m.push(c);
        }
    }
    m.push(Method::Adaptive);
    m
}

/// Every tolerance × method that compresses, relit under every lighting condition.
fn sweep(
    sc: &Scene,
    lighting: &[Lighting],
    args: &AnalyzeArgs,
    timer: &Timer,
    say: &dyn Fn(String),
) -> anyhow::Result<Vec<AccPoint>> {
    let refs: Vec<Reference> = lighting.iter().map(|l| reference(sc, l)).collect();
    let active = sc.dense.mask.iter().filter(|&&m| m).count();
    let tolerances: &[f64] = if args.quick {
        &[0.1, 0.05]
    } else {
        &[0.2, 0.1, 0.05, 0.02]
    };
    let frames = if args.quick { 5 } else { 15 };
    let mut pts = Vec::new();
    for &tol in tolerances {
        for m in methods(args.quick, active) {
            let (model, rep) = match compress_model(sc, &sc.dense, tol, m, 0) {
                Ok(x) => x,
                Err(e) => {
                    say(format!("  skipped {m} at ε = {tol}: {e}"));
                    continue;
                }
            };
            let (rel_rms, psnr, ms, ms_min) =
                evaluate(&model, &sc.dense.mask, lighting, &refs, timer, frames)
                    .with_context(|| format!("relighting the {m} model at ε = {tol}"))?;
            say(format!(
                "  ε = {tol:<5} {:<14} image error {rel_rms:.4} ({psnr:.1} dB), {ms:.3} ms, \
                 cost {:.1}/px",
                m.to_string(),
                rep.cost_per_pixel
            ));
            pts.push(AccPoint {
                method: m.to_string(),
                tolerance: tol,
                rel_t: rep.rel_error,
                rel_rms,
                psnr,
                ms,
                ms_min,
                cost: rep.cost_per_pixel,
                blocks: rep.blocks,
                n_global: rep.n_global,
            });
        }
    }
    Ok(pts)
}

const HEADER: [&str; 13] = [
    "method",
    "tolerance",
    "rel_error_T",
    "image_rel_rms",
    "image_psnr_db",
    "frame_ms",
    "frame_ms_min",
    "timer",
    "cost_per_pixel",
    "blocks",
    "N",
    "pareto_time",
    "pareto_cost",
];

fn csv_rows(
    pts: &[AccPoint],
    front_t: &[bool],
    front_c: &[bool],
    timer_name: &str,
) -> Vec<Vec<String>> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| {
            vec![
                p.method.clone(),
                p.tolerance.to_string(),
                f(p.rel_t),
                f(p.rel_rms),
                format!("{:.3}", p.psnr),
                f(p.ms),
                f(p.ms_min),
                timer_name.to_string(),
                format!("{:.3}", p.cost),
                p.blocks.to_string(),
                p.n_global.to_string(),
                front_t[i].to_string(),
                front_c[i].to_string(),
            ]
        })
        .collect()
}

/// Error against `xs` (one per point): a line per method through the tolerances, and the front.
fn front_plot(pts: &[AccPoint], xs: &[f64], front: &[bool], x_label: String) -> Plot {
    let mut names: Vec<String> = pts.iter().map(|p| p.method.clone()).collect();
    names.dedup();
    names.sort();
    names.dedup();
    let mut series = Vec::new();
    for (ci, name) in names.iter().enumerate() {
        let mut s: Vec<(f64, f64, f64)> = pts
            .iter()
            .zip(xs)
            .filter(|(p, _)| &p.method == name)
            .map(|(p, &x)| (p.tolerance, x, p.rel_rms))
            .collect();
        s.sort_by(|a, b| b.0.total_cmp(&a.0));
        series.push(
            Series::new(
                name.clone(),
                s.iter().map(|q| (q.1, q.2)).collect(),
                Kind::LinePoints,
            )
            .colour(ci),
        );
    }
    let mut fr: Vec<(f64, f64)> = pts
        .iter()
        .zip(xs)
        .zip(front.iter())
        .filter(|(_, on)| **on)
        .map(|((p, &x), _)| (x, p.rel_rms))
        .collect();
    fr.sort_by(|a, b| a.0.total_cmp(&b.0));
    series.push(Series::new("Pareto front", fr, Kind::Thin));
    Plot {
        title: format!("relit-image error versus {}", &x_label),
        x_label,
        y_label: "relative RMS image error".into(),
        log_x: true,
        log_y: true,
        legend: None,
        series,
    }
}

/// `summary.json`'s `accuracy`: adaptive against global at ε = 0.05 and the fronts' points.
fn headline(pts: &[AccPoint], front_t: &[bool], front_c: &[bool], timer_name: &str) -> Value {
    let at = |method: &str, tol: f64| {
        pts.iter()
            .find(|p| p.method == method && (p.tolerance - tol).abs() < 1e-12)
    };
    let mut headline = json!({ "timer": timer_name, "points": pts.len() });
    if let (Some(a), Some(g)) = (at("adaptive", 0.05), at("global", 0.05)) {
        headline["adaptive_vs_global_at_0.05"] = json!({
            "adaptive": { "ms": a.ms, "ms_min": a.ms_min, "cost": a.cost, "image_rel_rms": a.rel_rms, "psnr": a.psnr },
            "global": { "ms": g.ms, "ms_min": g.ms_min, "cost": g.cost, "image_rel_rms": g.rel_rms, "psnr": g.psnr },
            "cost_ratio": g.cost / a.cost,
            "time_ratio": g.ms_min / a.ms_min,
        });
    }
    let on = |front: &[bool]| {
        pts.iter()
            .zip(front)
            .filter(|(_, on)| **on)
            .map(|(p, _)| format!("{}@{}", p.method, p.tolerance))
            .collect::<Vec<_>>()
    };
    headline["pareto_time"] = json!(on(front_t));
    headline["pareto_cost"] = json!(on(front_c));
    headline
}

/// Accuracy versus frame time and versus model cost, with the Pareto fronts.
pub(crate) fn accuracy(
    sc: &Scene,
    lighting: &[Lighting],
    args: &AnalyzeArgs,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
    say: &dyn Fn(String),
) -> anyhow::Result<()> {
    let timer = Timer::new(args, say);
    let timer_name = timer.name();
    let pts = sweep(sc, lighting, args, &timer, say)?;
    // Time is the fastest of the timed frames: other jobs on the machine only ever add to a
    // frame, so the minimum is the stable estimate (the median is in the CSV beside it).
    let front_t = pareto(
        &pts.iter()
            .map(|p| (p.ms_min, p.rel_rms))
            .collect::<Vec<_>>(),
    );
    let front_c = pareto(&pts.iter().map(|p| (p.cost, p.rel_rms)).collect::<Vec<_>>());
    let rows = csv_rows(&pts, &front_t, &front_c, &timer_name);
    for (stem, xs, front, xl, caption) in [
        (
            "accuracy_time",
            pts.iter().map(|p| p.ms_min).collect::<Vec<_>>(),
            &front_t,
            format!("fastest frame, ms ({timer_name})"),
            "Headline: relit-image error against a⊙(T L), averaged over the environments and \
             rotations, versus the frame time (the fastest of the timed frames; the median is \
             in the CSV); one line per method through the tolerances, the black line is the \
             Pareto front.",
        ),
        (
            "accuracy_cost",
            pts.iter().map(|p| p.cost).collect::<Vec<_>>(),
            &front_c,
            "model cost, multiply-adds per pixel".to_string(),
            "The same sweep against the model cost Σ n_i (N + p_i) / P, with its Pareto front.",
        ),
    ] {
        let plot = front_plot(&pts, &xs, front, xl);
        save(out, stem, caption, &plot, &HEADER, &rows, figures)?;
    }
    summary["accuracy"] = headline(&pts, &front_t, &front_c, &timer_name);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pareto_front_keeps_only_improvements() {
        let pts = [(1.0, 0.5), (2.0, 0.6), (3.0, 0.1), (0.5, 0.9), (3.0, 0.05)];
        let front = pareto(&pts);
        assert_eq!(front, vec![true, false, false, true, true]);
    }
}
