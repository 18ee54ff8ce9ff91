//! The headline analysis: the relit image's error under the probe lights (the accuracy a model
//! reports, `compress::accuracy`) against frame time and against model cost, over a sweep of
//! tolerances × methods, with the Pareto fronts and each method's cost at the default's error.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use compress::accuracy::ProbeSet;
use compress::probe_reference::ProbeReference;
use compress::{CompressSettings, Method};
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
    /// The worst probe's image error, its median and the worst 95th percentile.
    worst: f64,
    median: f64,
    worst_p95: f64,
    /// Plain relative RMS and PSNR of the GPU's images against `a ⊙ (T L)` under the
    /// environments, averaged.
    rel_rms: f64,
    psnr: f64,
    ms: f64,
    ms_min: f64,
    cost: f64,
    blocks: usize,
    n_global: usize,
}

/// The sweep's methods: `--methods`, or every baseline with the defaults.
fn methods(args: &AnalyzeArgs, active: usize) -> anyhow::Result<Vec<Method>> {
    if !args.methods.is_empty() {
        return args
            .methods
            .iter()
            .map(|m| m.parse::<Method>().map_err(anyhow::Error::from))
            .collect();
    }
    let k = |p: usize| (active / p).max(2);
    if args.quick {
        return Ok(vec![
            Method::Global,
            Method::Blocks(8),
            Method::Cpca(k(64)),
            Method::Adaptive,
            Method::ImageAdaptive,
        ]);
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
    m.push(Method::ImageAdaptive);
    Ok(m)
}

/// The tolerances swept for `method`. `image-adaptive`'s ε bounds the image error itself; the
/// others bound `‖T − T̃‖/‖T‖`, which must be far tighter for the same image error.
fn tolerances(args: &AnalyzeArgs, method: Method) -> Vec<f64> {
    let image = method == Method::ImageAdaptive;
    match (image, args.quick) {
        (true, _) if !args.image_tolerances.is_empty() => args.image_tolerances.clone(),
        (false, _) if !args.tolerances.is_empty() => args.tolerances.clone(),
        (true, true) => vec![0.1, 0.05],
        (false, true) => vec![0.05, 0.01],
        (true, false) => vec![0.2, 0.1, 0.05, 0.02],
        (false, false) => vec![0.05, 0.02, 0.01, 0.005, 0.002],
    }
}

/// The tolerance of the model the default bake makes, and its method.
const DEFAULT_POINT: (Method, f64) = (Method::ImageAdaptive, 0.05);

/// One compression of the sweep: `image-adaptive` against `probes`, the others by
/// [`compress_model`].
fn compress_point(
    sc: &Scene,
    probes: &ProbeSet,
    tolerance: f64,
    method: Method,
) -> anyhow::Result<(compress::Model, compress::CompressReport)> {
    if method != Method::ImageAdaptive {
        return Ok(compress_model(sc, &sc.dense, tolerance, method, 0)?);
    }
    let cs = CompressSettings {
        tolerance,
        method,
        ..Default::default()
    };
    let (mut m, r) = compress::compress_image(&sc.dense, &cs, probes, &|_| {})?;
    m.albedo = sc.albedo.clone();
    m.normal = sc.normal.clone();
    Ok((m, r))
}

/// Every tolerance × method that compresses, measured under the probes and relit and timed
/// under every lighting condition.
fn sweep(
    sc: &Scene,
    lighting: &[Lighting],
    args: &AnalyzeArgs,
    timer: &Timer,
    say: &dyn Fn(String),
) -> anyhow::Result<Vec<AccPoint>> {
    let refs: Vec<Reference> = lighting.iter().map(|l| reference(sc, l)).collect();
    let cube = bake::Cubemap::new(sc.settings.cube);
    let probes = crate::pipeline::default_probes(&cube)?;
    let probe_ref = ProbeReference::new(&sc.dense, &probes)?;
    let active = sc.dense.mask.iter().filter(|&&m| m).count();
    let frames = if args.quick { 5 } else { 15 };
    let mut pts = Vec::new();
    for m in methods(args, active)? {
        for tol in tolerances(args, m) {
            let t = Instant::now();
            let (model, rep) = match compress_point(sc, &probes, tol, m) {
                Ok(x) => x,
                Err(e) => {
                    say(format!("  skipped {m} at ε = {tol}: {e:#}"));
                    continue;
                }
            };
            let seconds = t.elapsed().as_secs_f64();
            let pe = probe_ref.errors(&model, &probes)?;
            let (rel_rms, psnr, ms, ms_min) =
                evaluate(&model, &sc.dense.mask, lighting, &refs, timer, frames)
                    .with_context(|| format!("relighting the {m} model at ε = {tol}"))?;
            say(format!(
                "  ε = {tol:<5} {:<14} worst probe {:.4} (median {:.4}), {ms_min:.1} ms, \
                 cost {:.1}/px, compressed in {seconds:.1} s",
                m.to_string(),
                pe.worst,
                pe.median,
                rep.cost_per_pixel
            ));
            pts.push(AccPoint {
                method: m.to_string(),
                tolerance: tol,
                rel_t: rep.rel_error,
                worst: pe.worst,
                median: pe.median,
                worst_p95: pe.worst_p95,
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

const HEADER: [&str; 16] = [
    "method",
    "tolerance",
    "rel_error_T",
    "image_error_worst",
    "image_error_median",
    "image_p95_worst",
    "env_rel_rms",
    "env_psnr_db",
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
                f(p.worst),
                f(p.median),
                f(p.worst_p95),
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
            .map(|(p, &x)| (p.tolerance, x, p.worst))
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
        .map(|((p, &x), _)| (x, p.worst))
        .collect();
    fr.sort_by(|a, b| a.0.total_cmp(&b.0));
    series.push(Series::new("Pareto front", fr, Kind::Thin));
    Plot {
        title: format!("relit-image error versus {}", &x_label),
        x_label,
        y_label: "image error, worst probe".into(),
        log_x: true,
        log_y: true,
        legend: None,
        series,
    }
}

/// `summary.json`'s `accuracy`: the fronts' points, and each method's cheapest model whose
/// worst probe error is within the default model's ([`DEFAULT_POINT`]), against it.
fn headline(pts: &[AccPoint], front_t: &[bool], front_c: &[bool], timer_name: &str) -> Value {
    let mut headline = json!({ "timer": timer_name, "points": pts.len() });
    let (dm, dt) = DEFAULT_POINT;
    let default = pts
        .iter()
        .find(|p| p.method == dm.to_string() && (p.tolerance - dt).abs() < 1e-12);
    if let Some(d) = default {
        let mut names: Vec<&str> = pts.iter().map(|p| p.method.as_str()).collect();
        names.sort();
        names.dedup();
        let mut at_equal = serde_json::Map::new();
        for name in names {
            let mine = pts.iter().filter(|p| p.method == name);
            let best = mine
                .clone()
                .filter(|p| p.worst <= d.worst)
                .min_by(|a, b| a.cost.total_cmp(&b.cost));
            let closest = mine.min_by(|a, b| a.worst.total_cmp(&b.worst));
            at_equal.insert(
                name.to_string(),
                match (best, closest) {
                    (Some(p), _) => json!({
                        "tolerance": p.tolerance, "cost": p.cost, "image_error_worst": p.worst,
                        "frame_ms_min": p.ms_min, "cost_over_default": p.cost / d.cost,
                        "time_over_default": p.ms_min / d.ms_min,
                    }),
                    (None, Some(p)) => json!({
                        "reached": false, "least_error": p.worst, "at_tolerance": p.tolerance,
                        "cost": p.cost, "cost_over_default": p.cost / d.cost,
                    }),
                    (None, None) => Value::Null,
                },
            );
        }
        headline["default"] = json!({
            "method": d.method, "tolerance": d.tolerance, "cost": d.cost,
            "image_error_worst": d.worst, "image_error_median": d.median,
            "image_p95_worst": d.worst_p95, "frame_ms": d.ms, "frame_ms_min": d.ms_min,
        });
        headline["at_default_error"] = Value::Object(at_equal);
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
    let front_t = pareto(&pts.iter().map(|p| (p.ms_min, p.worst)).collect::<Vec<_>>());
    let front_c = pareto(&pts.iter().map(|p| (p.cost, p.worst)).collect::<Vec<_>>());
    let rows = csv_rows(&pts, &front_t, &front_c, &timer_name);
    for (stem, xs, front, xl, caption) in [
        (
            "accuracy_time",
            pts.iter().map(|p| p.ms_min).collect::<Vec<_>>(),
            &front_t,
            format!("fastest frame, ms ({timer_name})"),
            "Headline: the relit image's error under the worst of the probe lights (suns, sky, \
             env maps; the accuracy a bake reports), against a⊙(T L), versus the frame time \
             (the fastest of the timed frames; the median is in the CSV); one line per method \
             through the tolerances, the black line is the Pareto front.",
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
