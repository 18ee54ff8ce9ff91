//! The five analyses of `relight analyze`, each writing `<stem>.png` and `<stem>.csv`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use compress::analysis::{self, FlatlandLobe};
use compress::{CompressSettings, Method};
use plotters::chart::SeriesLabelPosition;
use serde_json::{Value, json};

use super::plot::{Kind, Plot, Series, write_csv};
use super::{AnalyzeArgs, Lighting, Scene};

type Figures = Vec<(String, String)>;

fn f(v: f64) -> String {
    format!("{v:.6e}")
}

fn save(
    out: &Path,
    stem: &str,
    caption: &str,
    plot: &Plot,
    header: &[&str],
    rows: &[Vec<String>],
    figures: &mut Figures,
) -> anyhow::Result<()> {
    plot.save(&out.join(format!("{stem}.png")))?;
    write_csv(&out.join(format!("{stem}.csv")), header, rows)?;
    figures.push((stem.to_string(), caption.to_string()));
    Ok(())
}

/// Further seeds [`compress_model`] tries when a factorisation does not converge.
const FACTORISATION_RETRIES: u64 = 3;

fn compress_model(
    sc: &Scene,
    dense: &compress::DenseSource,
    tolerance: f64,
    method: Method,
    mu_centres: usize,
) -> Result<(compress::Model, compress::CompressReport), compress::CompressError> {
    let cs = CompressSettings {
        tolerance,
        method,
        mu_centres,
        ..Default::default()
    };
    // A factorisation that does not converge depends on the random sample (faer's thin SVD
    // fails on some blocks of some 256² bakes): retry with other seeds rather than lose the
    // point.
    let mut result = compress::compress(dense, &cs, &|_| {});
    for k in 1..=FACTORISATION_RETRIES {
        if !matches!(result, Err(compress::CompressError::Factorization { .. })) {
            break;
        }
        let retry = CompressSettings {
            seed: cs.seed.wrapping_add(k),
            ..cs.clone()
        };
        result = compress::compress(dense, &retry, &|_| {});
    }
    let (mut m, r) = result?;
    if dense.width * dense.height == sc.albedo.len() {
        m.albedo = sc.albedo.clone();
        m.normal = sc.normal.clone();
    }
    Ok((m, r))
}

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

enum Timer {
    Gpu(Box<render::Gpu>),
    Cpu,
}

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
    let (mut rel, mut psnr) = (0.0, 0.0);
    let params = |l: &Lighting| render::FrameParams {
        yaw_deg: l.yaw_deg,
        ..Default::default()
    };
    let ms = match timer {
        Timer::Gpu(gpu) => {
            let (d, q) = (&gpu.device, &gpu.queue);
            let mut rl = render::Relighter::new(d, q, model, &lighting[0].env)?;
            for (i, (l, r)) in lighting.iter().zip(refs).enumerate() {
                if i > 0 && l.name.split('@').next() != lighting[i - 1].name.split('@').next() {
                    rl.set_environment(d, q, &l.env)?;
                }
                rl.render(d, q, &params(l))?;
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
            let last = params(&lighting[lighting.len() - 1]);
            let mut times = Vec::new();
            let cpu_adapter = gpu.adapter_info.device_type == eframe::wgpu::DeviceType::Cpu;
            for _ in 0..frames {
                // A whole frame each time: a repeated one would only re-run the output copy.
                rl.invalidate();
                times.push(rl.render(d, q, &last)?.frame_ms(cpu_adapter));
            }
            times
        }
        Timer::Cpu => {
            let mut times = Vec::new();
            for (l, r) in lighting.iter().zip(refs) {
                let t = Instant::now();
                let img = render::cpu::render(model, &l.env, &params(l))?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                let (a, b) = image_error(mask, &img, r);
                rel += a;
                psnr += b;
            }
            times
        }
    };
    let k = lighting.len().max(1) as f64;
    let fastest = ms.iter().copied().fold(f64::INFINITY, f64::min);
    Ok((rel / k, psnr / k, median(ms), fastest))
}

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

/// 1. Accuracy versus GPU frame time and versus model cost, with the Pareto fronts.
pub(crate) fn accuracy(
    sc: &Scene,
    lighting: &[Lighting],
    args: &AnalyzeArgs,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
    say: &dyn Fn(String),
) -> anyhow::Result<()> {
    let timer = if args.cpu {
        Timer::Cpu
    } else {
        match render::Gpu::new_headless() {
            Ok(g) => Timer::Gpu(Box::new(g)),
            Err(e) => {
                say(format!("no GPU adapter ({e}): timing the CPU twin instead"));
                Timer::Cpu
            }
        }
    };
    let timer_name = match &timer {
        Timer::Gpu(g) => format!("gpu:{}", g.adapter_info.name.replace(',', " ")),
        Timer::Cpu => "cpu".to_string(),
    };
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
                evaluate(&model, &sc.dense.mask, lighting, &refs, &timer, frames)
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
    // Time is the fastest of the timed frames: other jobs on the machine only ever add to a
    // frame, so the minimum is the stable estimate (the median is in the CSV beside it).
    let front_t = pareto(
        &pts.iter()
            .map(|p| (p.ms_min, p.rel_rms))
            .collect::<Vec<_>>(),
    );
    let front_c = pareto(&pts.iter().map(|p| (p.cost, p.rel_rms)).collect::<Vec<_>>());
    let header = [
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
    let rows: Vec<Vec<String>> = pts
        .iter()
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
                timer_name.clone(),
                format!("{:.3}", p.cost),
                p.blocks.to_string(),
                p.n_global.to_string(),
                front_t[i].to_string(),
                front_c[i].to_string(),
            ]
        })
        .collect();
    let mut names: Vec<String> = pts.iter().map(|p| p.method.clone()).collect();
    names.dedup();
    names.sort();
    names.dedup();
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
        let mut series = Vec::new();
        for (ci, name) in names.iter().enumerate() {
            let mut s: Vec<(f64, f64, f64)> = pts
                .iter()
                .zip(&xs)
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
            .zip(&xs)
            .zip(front.iter())
            .filter(|(_, on)| **on)
            .map(|((p, &x), _)| (x, p.rel_rms))
            .collect();
        fr.sort_by(|a, b| a.0.total_cmp(&b.0));
        series.push(Series::new("Pareto front", fr, Kind::Thin));
        let plot = Plot {
            title: format!("relit-image error versus {}", &xl),
            x_label: xl,
            y_label: "relative RMS image error".into(),
            log_x: true,
            log_y: true,
            legend: None,
            series,
        };
        save(out, stem, caption, &plot, &header, &rows, figures)?;
    }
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
    headline["pareto_time"] = json!(
        pts.iter()
            .zip(&front_t)
            .filter(|(_, on)| **on)
            .map(|(p, _)| format!("{}@{}", p.method, p.tolerance))
            .collect::<Vec<_>>()
    );
    headline["pareto_cost"] = json!(
        pts.iter()
            .zip(&front_c)
            .filter(|(_, on)| **on)
            .map(|(p, _)| format!("{}@{}", p.method, p.tolerance))
            .collect::<Vec<_>>()
    );
    summary["accuracy"] = headline;
    Ok(())
}

/// 2. Cost versus patch size for fixed blocks and CPCA (Fig. 9a, b), both terms, p* marked.
pub(crate) fn cost_vs_patch(
    sc: &Scene,
    args: &AnalyzeArgs,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let d = &sc.dense;
    let (_, rep) = compress_model(sc, d, 0.05, Method::Adaptive, 4)?;
    let est = &rep.estimate;
    summary["estimate"] = json!({
        "slope": est.slope, "mu": est.mu, "mu_binary": est.mu_binary,
        "p_star": est.p_star, "p_star_binary": est.p_star_binary, "p_opt": est.p_opt,
        "N": rep.n_global, "adaptive_cost_per_pixel": rep.cost_per_pixel,
        "adaptive_blocks": rep.blocks,
        "adaptive_mean_patch": rep.active_pixels as f64 / rep.blocks.max(1) as f64,
    });
    let cs = CompressSettings {
        tolerance: 0.05,
        ..Default::default()
    };
    let side_max = d.width.min(d.height);
    // Sides in steps of about √2 (areas ×2): with powers of two alone the areas are 4× apart,
    // and the minimum of a flat curve cannot be located to better than that.
    let sides: Vec<usize> = [2usize, 3, 4, 6, 8, 11, 16, 23, 32]
        .into_iter()
        .filter(|&s| s <= side_max && (!args.quick || s <= 16))
        .collect();
    let active = rep.active_pixels.max(1);
    let mut counts: Vec<usize> = (if args.quick {
        vec![256, 64, 16]
    } else {
        vec![512, 128, 32, 8]
    })
    .into_iter()
    .map(|p| (active / p).max(1))
    .collect();
    counts.dedup();
    let mut blocks = analysis::cost_vs_block_size(d, &cs, &sides)?;
    // Then every side between the coarse minimum's neighbours: the √2 steps only bracket the
    // minimum (areas 2× apart), and eq. 27's p* is to be compared with the best area.
    if !args.quick {
        let refine = refinement_sides(&blocks);
        blocks.extend(analysis::cost_vs_block_size(d, &cs, &refine)?);
        blocks.sort_by_key(|c| c.param);
    }
    let cpca = analysis::cost_vs_clusters(d, &cs, &counts)?;
    let mut best = json!({});
    for (stem, pts, p_star, name, caption) in [
        (
            "cost_blocks",
            &blocks,
            est.p_star,
            "fixed blocks",
            "Fig. 9a: cost per pixel of fixed B×B blocks (B in steps of about √2, then every B \
             between the cheapest one's neighbours) versus mean \
             patch area, the global-to-local term n·N (blue) and the local-to-pixel term n·p \
             (red) apart; eq. 27's p* (green, quadtree μ: where a block and its four children \
             cost the same) and p_opt = N(1 − s)/s (orange: the minimum of the same constant-μ \
             cost model, between p*/4 and p*).",
        ),
        (
            "cost_cpca",
            &cpca,
            est.p_star_binary,
            "CPCA",
            "Fig. 9b: the same for CPCA with K clusters (mean cluster size P/K), p* from the \
             binary μ, and p_opt (the same for any r).",
        ),
    ] {
        let area = |c: &analysis::CostPoint| active as f64 / c.blocks.max(1) as f64;
        let line = |sel: fn(&analysis::CostPoint) -> f64| -> Vec<(f64, f64)> {
            pts.iter().map(|c| (area(c), sel(c))).collect()
        };
        let mut series = vec![
            Series::new("total", line(|c| c.cost_per_pixel), Kind::LinePoints),
            Series::new("n·N / P", line(|c| c.global_term_per_pixel), Kind::Line).colour(0),
            Series::new("n·p / P", line(|c| c.pixel_term_per_pixel), Kind::Line).colour(1),
        ];
        if let Some(ps) = p_star {
            series
                .push(Series::new(format!("p* = {ps:.0}"), vec![(ps, 0.0)], Kind::VLine).colour(2));
        }
        if let Some(po) = est.p_opt {
            series.push(
                Series::new(format!("p_opt = {po:.0}"), vec![(po, 0.0)], Kind::VLine).colour(3),
            );
        }
        let plot = Plot {
            title: format!("cost versus patch size, {name} (ε = 0.05)"),
            x_label: "patch area p, pixels".into(),
            y_label: "multiply-adds per pixel".into(),
            log_x: true,
            log_y: true,
            legend: Some(SeriesLabelPosition::UpperMiddle),
            series,
        };
        let rows: Vec<Vec<String>> = pts
            .iter()
            .map(|c| {
                vec![
                    c.param.to_string(),
                    f(area(c)),
                    c.blocks.to_string(),
                    c.n_global.to_string(),
                    f(c.global_term_per_pixel),
                    f(c.pixel_term_per_pixel),
                    f(c.cost_per_pixel),
                    f(c.rel_error),
                    p_star.map_or("nan".into(), f),
                    est.p_opt.map_or("nan".into(), f),
                ]
            })
            .collect();
        let header = [
            "param",
            "mean_patch_pixels",
            "blocks",
            "N",
            "global_term_per_pixel",
            "pixel_term_per_pixel",
            "cost_per_pixel",
            "rel_error",
            "p_star",
            "p_opt",
        ];
        save(out, stem, caption, &plot, &header, &rows, figures)?;
        if let Some(m) = pts
            .iter()
            .min_by(|a, b| a.cost_per_pixel.total_cmp(&b.cost_per_pixel))
        {
            // For fixed blocks, the predictions against the block area B² as well.
            let b2 = (stem == "cost_blocks").then(|| (m.param * m.param) as f64);
            best[stem] = json!({
                "param": m.param, "mean_patch": area(m), "cost_per_pixel": m.cost_per_pixel,
                "p_star": p_star, "p_opt": est.p_opt, "block_area": b2,
                "p_star_over_block_area": p_star.zip(b2).map(|(p, b)| p / b),
                "p_opt_over_block_area": est.p_opt.zip(b2).map(|(p, b)| p / b),
            });
        }
    }
    summary["cost_vs_patch"] = best;
    Ok(())
}

/// The block sides strictly between the neighbours of the cheapest point of a sweep (sorted
/// by side) that the sweep does not have yet.
pub(crate) fn refinement_sides(points: &[analysis::CostPoint]) -> Vec<usize> {
    let Some(k) = (0..points.len()).min_by(|&a, &b| {
        points[a]
            .cost_per_pixel
            .total_cmp(&points[b].cost_per_pixel)
    }) else {
        return Vec::new();
    };
    let lo = points[k.saturating_sub(1)].param;
    let hi = points[(k + 1).min(points.len() - 1)].param;
    (lo + 1..hi)
        .filter(|s| points.iter().all(|c| c.param != *s))
        .collect()
}

/// Largest image side of the cost-versus-resolution study without `--force`.
pub(crate) const MAX_STUDY_SIDE: usize = 512;
/// Smallest image side of the study.
pub(crate) const MIN_STUDY_SIDE: usize = 8;
/// Cube resolution the study re-bakes at unless `--scaling-cube` says otherwise (the model's R
/// when smaller).
const STUDY_CUBE: usize = 8;
/// Largest fixed-block side the study tries.
const MAX_STUDY_BLOCK: usize = 32;

/// Image sides of the cost-versus-resolution study: `requested` sorted and deduplicated, or 64,
/// 128, 256 (32, 64 when `quick`).
pub(crate) fn study_resolutions(requested: &[usize], quick: bool) -> Vec<usize> {
    let mut r = if !requested.is_empty() {
        requested.to_vec()
    } else if quick {
        vec![32, 64]
    } else {
        vec![64, 128, 256]
    };
    r.sort_unstable();
    r.dedup();
    r
}

/// Cube resolution R of the study's re-bakes: `requested`, or the model's R capped at 8.
pub(crate) fn study_cube(requested: Option<usize>, model_cube: usize) -> usize {
    requested.unwrap_or(model_cube.min(STUDY_CUBE))
}

/// Fixed-block sides around the predicted optimum `p*`: the power of two nearest `√p*` (8 when
/// `p*` is unknown) with its half and double (with its double only when `quick`). Sides are
/// powers of two in `[2, max_side]`; near either end the window shifts inwards, so there are
/// always three (two) distinct sides when the range holds them.
pub(crate) fn block_sides_around(p_star: Option<f64>, max_side: usize, quick: bool) -> Vec<usize> {
    let powers: Vec<usize> = (1..usize::BITS)
        .map(|k| 1usize << k)
        .take_while(|&b| b <= max_side.max(2))
        .collect();
    let root = p_star
        .filter(|p| p.is_finite() && *p > 0.0)
        .map_or(8.0, f64::sqrt);
    let want = root.log2().round().max(1.0) as usize;
    let centre = (want - 1).min(powers.len() - 1);
    let (below, len) = if quick { (0, 2) } else { (1, 3) };
    let len = len.min(powers.len());
    let start = centre.saturating_sub(below).min(powers.len() - len);
    powers[start..start + len].to_vec()
}

/// `(2μ)²` per doubling of the image side, for a step from side `from` to side `to`:
/// `(2μ)^(2·log₂(to/from))`.
pub(crate) fn predicted_ratio(mu: f64, from: usize, to: usize) -> f64 {
    let doublings = (to as f64 / from as f64).log2();
    (4.0 * mu * mu).powf(doublings)
}

/// The histogram bin of a block of `p` pixels: `k` with `4^k ≤ p < 4^(k+1)`.
pub(crate) fn area_bin(p: u32) -> u32 {
    p.max(1).ilog2() / 2
}

/// One resolution of the study.
struct StudyRow {
    res: usize,
    height: usize,
    active: usize,
    best: String,
    cost_total: u64,
    cost_per_pixel: f64,
    n_global: usize,
    /// Binary μ and `p*` (quadtree) estimated at this resolution.
    mu_binary: Option<f64>,
    p_star: Option<f64>,
    seconds: f64,
}

/// Step 3: the minimum cost at several resolutions against the predicted (2μ)² per doubling
/// (Fig. 9c), and the adaptive block-size histograms (Fig. 9d, e).
pub(crate) fn cost_vs_resolution(
    sc: &Scene,
    args: &AnalyzeArgs,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
    say: &dyn Fn(String),
) -> anyhow::Result<()> {
    let (base_w, base_h) = (sc.settings.width as usize, sc.settings.height as usize);
    let ress = study_resolutions(&args.resolutions, args.quick);
    let cube = study_cube(args.scaling_cube, sc.settings.cube);
    let lights = bake::Cubemap::new(cube).lights();
    let mut cand_rows = Vec::new();
    let mut hist_rows = Vec::new();
    let mut curves = Vec::new();
    let mut hists = Vec::new();
    let mut rows: Vec<StudyRow> = Vec::new();
    for (ri, &r) in ress.iter().enumerate() {
        let t_r = Instant::now();
        let h = (r * base_h / base_w.max(1)).max(1);
        let traced;
        let d = if r == base_w && h == base_h && cube == sc.settings.cube {
            &sc.dense
        } else {
            let s = bake::BakeSettings {
                width: r as u32,
                height: h as u32,
                cube,
                ..sc.settings.clone()
            };
            traced = super::trace(&sc.scene, &s, args.quiet)?.0;
            &traced
        };
        let active = d.mask.iter().filter(|&&m| m).count();
        let mut best: Option<(String, u64, f64, usize)> = None;
        let mut consider = |name: String, rep: &compress::CompressReport| {
            let mean_p = rep.active_pixels as f64 / rep.blocks.max(1) as f64;
            cand_rows.push(vec![
                r.to_string(),
                name.clone(),
                f(mean_p),
                rep.cost_total.to_string(),
                f(rep.cost_per_pixel),
                rep.n_global.to_string(),
                f(rep.rel_error),
            ]);
            if best.as_ref().is_none_or(|b| rep.cost_total < b.1) {
                best = Some((name, rep.cost_total, rep.cost_per_pixel, rep.n_global));
            }
            mean_p
        };
        // The adaptive quadtree, with the μ estimate at this resolution.
        let (mut mu_b, mut p_star) = (None, None);
        match compress_model(sc, d, 0.05, Method::Adaptive, 4) {
            Ok((model, rep)) => {
                mu_b = rep.estimate.mu_binary;
                p_star = rep.estimate.p_star;
                let mean_p = consider("adaptive".into(), &rep);
                curves.push(
                    Series::new(
                        format!("{r}×{h} adaptive"),
                        vec![(mean_p, rep.cost_total as f64)],
                        Kind::Points,
                    )
                    .colour(ri),
                );
                // Bins [4^k, 4^(k+1)): one per quadtree level (blocks the mask clips fall
                // into the bin below their square's).
                let mut bins = std::collections::BTreeMap::<u32, usize>::new();
                for b in &model.blocks {
                    *bins.entry(area_bin(b.p)).or_default() += 1;
                }
                let total = model.blocks.len().max(1) as f64;
                hists.push(
                    Series::new(
                        format!("{r}×{h} ({} blocks)", model.blocks.len()),
                        bins.iter()
                            .map(|(&k, &c)| ((1u64 << (2 * k)) as f64, c as f64 / total))
                            .collect(),
                        Kind::LinePoints,
                    )
                    .colour(ri),
                );
                for (&k, &c) in &bins {
                    hist_rows.push(vec![
                        r.to_string(),
                        (1u64 << (2 * k)).to_string(),
                        (1u64 << (2 * k + 2)).to_string(),
                        c.to_string(),
                    ]);
                }
            }
            Err(e) => say(format!("  skipped adaptive at {r}×{h}: {e}")),
        }
        // Fixed blocks at a few sides around the optimum.
        let mut curve = Vec::new();
        let max_side = (r.min(h) / 2).min(MAX_STUDY_BLOCK);
        for b in block_sides_around(p_star, max_side, args.quick) {
            let m = Method::Blocks(b);
            // The μ estimate does not depend on the method: take it from the blocks when the
            // quadtree failed.
            let centres = if mu_b.is_none() { 4 } else { 0 };
            match compress_model(sc, d, 0.05, m, centres) {
                Ok((_, rep)) => {
                    if mu_b.is_none() {
                        mu_b = rep.estimate.mu_binary;
                        p_star = rep.estimate.p_star;
                    }
                    let mean_p = consider(m.to_string(), &rep);
                    curve.push((mean_p, rep.cost_total as f64));
                }
                Err(e) => say(format!("  skipped {m} at {r}×{h}: {e}")),
            }
        }
        curves
            .push(Series::new(format!("{r}×{h} fixed blocks"), curve, Kind::LinePoints).colour(ri));
        let Some((bm, cost, cpp, n)) = best else {
            say(format!("  {r}×{h}: no compression succeeded"));
            continue;
        };
        let row = StudyRow {
            res: r,
            height: h,
            active,
            best: bm,
            cost_total: cost,
            cost_per_pixel: cpp,
            n_global: n,
            mu_binary: mu_b,
            p_star,
            seconds: t_r.elapsed().as_secs_f64(),
        };
        let step = rows.last().map(|p| {
            let measured = row.cost_total as f64 / p.cost_total as f64;
            let predicted = p.mu_binary.map(|m| predicted_ratio(m, p.res, r));
            (measured, predicted)
        });
        say(format!(
            "  {r}×{h}: {active} active pixels, minimum cost {cost} ({}, {cpp:.1}/px, N = {n}), \
             μ = {}{} [{:.1} s]",
            row.best,
            mu_b.map_or("?".into(), |m| format!("{m:.2}")),
            step.map_or(String::new(), |(me, pr)| format!(
                ", ×{me:.2} over the previous size against (2μ)² = {} predicted",
                pr.map_or("?".into(), |p| format!("{p:.2}"))
            )),
            row.seconds
        ));
        rows.push(row);
    }
    let plot = Plot {
        title: format!("total cost versus patch size at each resolution (ε = 0.05, R = {cube})"),
        x_label: "mean patch area p, pixels".into(),
        y_label: "total multiply-adds Σ n_i (N + p_i)".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::LowerRight),
        series: curves,
    };
    let rebake = if cube == sc.settings.cube {
        format!("re-baked at the model's cube R = {cube}")
    } else {
        format!(
            "re-baked at a smaller cube R = {cube} ({lights} lights; the model has R = {}) \
             to keep the study affordable",
            sc.settings.cube
        )
    };
    save(
        out,
        "cost_resolution",
        &format!(
            "Fig. 9c: total cost of fixed blocks at a few sizes around the predicted optimum \
             (lines) and of the adaptive quadtree (dots) at each resolution, {rebake}; the \
             minimum should grow by only (2μ)² per doubling of the side."
        ),
        &plot,
        &[
            "res",
            "method",
            "mean_patch_pixels",
            "cost_total",
            "cost_per_pixel",
            "N",
            "rel_error",
        ],
        &cand_rows,
        figures,
    )?;

    let mut scale_rows = Vec::new();
    let mut ratios = Vec::new();
    let mut pred_line = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let prev = i.checked_sub(1).map(|j| &rows[j]);
        let measured = prev.map(|p| row.cost_total as f64 / p.cost_total as f64);
        let mu_prev = prev.and_then(|p| p.mu_binary);
        let predicted = prev.and_then(|p| p.mu_binary.map(|m| predicted_ratio(m, p.res, row.res)));
        match (prev, predicted) {
            (None, _) => pred_line.push((row.res as f64, row.cost_total as f64)),
            (Some(_), Some(pr)) => {
                if let Some(&(_, c)) = pred_line.last() {
                    pred_line.push((row.res as f64, c * pr));
                }
            }
            (Some(_), None) => {}
        }
        if let (Some(p), Some(me)) = (prev, measured) {
            ratios.push(json!({
                "from": p.res, "to": row.res, "measured_ratio": me,
                "predicted_ratio": predicted, "mu_binary": mu_prev,
            }));
        }
        scale_rows.push(vec![
            row.res.to_string(),
            row.height.to_string(),
            row.active.to_string(),
            cube.to_string(),
            row.best.clone(),
            row.cost_total.to_string(),
            f(row.cost_per_pixel),
            row.n_global.to_string(),
            row.mu_binary.map_or("nan".into(), f),
            row.p_star.map_or("nan".into(), f),
            measured.map_or("nan".into(), f),
            predicted.map_or("nan".into(), f),
            f(row.seconds),
        ]);
    }
    let linear: Vec<(f64, f64)> = rows
        .first()
        .map(|r0| {
            rows.iter()
                .map(|r| {
                    let k = r.res as f64 / r0.res as f64;
                    (r.res as f64, r0.cost_total as f64 * k * k)
                })
                .collect()
        })
        .unwrap_or_default();
    let plot = Plot {
        title: format!("minimum total cost versus resolution (R = {cube})"),
        x_label: "image side, pixels".into(),
        y_label: "minimum total cost".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::UpperLeft),
        series: vec![
            Series::new(
                "measured",
                rows.iter()
                    .map(|r| (r.res as f64, r.cost_total as f64))
                    .collect(),
                Kind::LinePoints,
            )
            .colour(0),
            Series::new(
                "predicted: (2μ)² per doubling, μ at the smaller size",
                pred_line,
                Kind::Thin,
            )
            .colour(1),
            Series::new("linear in pixels (4× per doubling)", linear, Kind::Thin).colour(7),
        ],
    };
    save(
        out,
        "scaling",
        &format!(
            "Fig. 9c, summarised: the minimum total cost at each resolution ({rebake}); each \
             step's measured ratio sits beside the predicted (2μ)² per doubling, with the binary \
             μ estimated from patches at the smaller of the two sizes."
        ),
        &plot,
        &[
            "res",
            "height",
            "active_pixels",
            "cube",
            "best_method",
            "min_cost_total",
            "min_cost_per_pixel",
            "N",
            "mu_binary",
            "p_star",
            "measured_ratio",
            "predicted_ratio",
            "seconds",
        ],
        &scale_rows,
        figures,
    )?;
    let plot = Plot {
        title: "adaptive block sizes".into(),
        x_label: "block area p, pixels (bins from 4^k to 4^(k+1))".into(),
        y_label: "fraction of blocks".into(),
        log_x: true,
        log_y: false,
        legend: None,
        series: hists,
    };
    save(
        out,
        "block_sizes",
        &format!(
            "Fig. 9d, e: histogram of the adaptive quadtree's block areas at each resolution \
             ({rebake}); the paper shows CPCA cluster sizes."
        ),
        &plot,
        &["res", "p_low", "p_high", "blocks"],
        &hist_rows,
        figures,
    )?;
    summary["scaling"] = json!({ "cube": cube, "ratios": ratios });
    Ok(())
}

/// The active pixel nearest to `(fx·w, fy·h)`.
fn nearest_active(d: &compress::DenseSource, fx: f64, fy: f64) -> Option<(usize, usize)> {
    let (tx, ty) = (fx * d.width as f64, fy * d.height as f64);
    (0..d.width * d.height)
        .filter(|&p| d.mask[p])
        .map(|p| (p % d.width, p / d.width))
        .min_by(|a, b| {
            let da = (a.0 as f64 - tx).powi(2) + (a.1 as f64 - ty).powi(2);
            let db = (b.0 as f64 - tx).powi(2) + (b.1 as f64 - ty).powi(2);
            da.total_cmp(&db)
        })
}

/// Per-pixel shadow fraction and glossiness read off T itself: over the lights above the
/// surface (`n·ω > 0.1`), the ratio `T_j / (n·ω_j dω_j)` is constant for an unshadowed diffuse
/// pixel; the fraction of those lights whose ratio is below 5 % of the median is the shadow
/// fraction, and the ratio's coefficient of variation over the others is the glossiness.
fn shadow_and_gloss(sc: &Scene) -> (Vec<f64>, Vec<f64>) {
    let d = &sc.dense;
    let cube = bake::Cubemap::new(sc.settings.cube);
    let (mut shadow, mut gloss) = (vec![0.0; d.mask.len()], vec![0.0; d.mask.len()]);
    for (x, row) in d.t.chunks_exact(d.lights).enumerate() {
        if !d.mask[x] {
            continue;
        }
        let n = glam::DVec3::new(
            sc.normal[x][0] as f64,
            sc.normal[x][1] as f64,
            sc.normal[x][2] as f64,
        );
        let mut ratios: Vec<f64> = (0..d.lights)
            .filter_map(|j| {
                let c = n.dot(cube.direction(j));
                (c > 0.1).then(|| row[j] as f64 / (c * cube.solid_angle(j)))
            })
            .collect();
        if ratios.is_empty() {
            continue;
        }
        ratios.sort_by(f64::total_cmp);
        let med = ratios[ratios.len() / 2];
        let lit: Vec<f64> = ratios
            .iter()
            .copied()
            .filter(|&r| r >= 0.05 * med)
            .collect();
        shadow[x] = 1.0 - lit.len() as f64 / ratios.len() as f64;
        let mean = lit.iter().sum::<f64>() / lit.len().max(1) as f64;
        let var = lit.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / lit.len().max(1) as f64;
        gloss[x] = if mean > 0.0 { var.sqrt() / mean } else { 0.0 };
    }
    (shadow, gloss)
}

/// Mean of `v` over the active pixels of the `(2k+1)²` window around each pixel.
fn box_mean(d: &compress::DenseSource, v: &[f64], k: usize) -> Vec<f64> {
    let (w, h) = (d.width, d.height);
    (0..w * h)
        .map(|p| {
            let (px, py) = (p % w, p / w);
            let (mut s, mut c) = (0.0, 0usize);
            for y in py.saturating_sub(k)..(py + k + 1).min(h) {
                for x in px.saturating_sub(k)..(px + k + 1).min(w) {
                    if d.mask[y * w + x] {
                        s += v[y * w + x];
                        c += 1;
                    }
                }
            }
            if c > 0 { s / c as f64 } else { 0.0 }
        })
        .collect()
}

/// Patch centres for Fig. 7: the most shadowed, the most glossy and the most mixed active
/// region (window means of [`shadow_and_gloss`]), and the active pixel nearest the centre.
fn region_centres(sc: &Scene) -> Vec<(&'static str, (usize, usize))> {
    let d = &sc.dense;
    let (s, g) = shadow_and_gloss(sc);
    let k = (d.width.min(d.height) / 16).max(1);
    let (s, g) = (box_mean(d, &s, k), box_mean(d, &g, k));
    let norm = |v: &[f64]| {
        let m = v.iter().copied().fold(0.0, f64::max);
        v.iter()
            .map(|x| if m > 0.0 { x / m } else { 0.0 })
            .collect::<Vec<_>>()
    };
    let (s, g) = (norm(&s), norm(&g));
    let best = |score: &dyn Fn(usize) -> f64| {
        (0..d.mask.len())
            .filter(|&p| d.mask[p])
            .max_by(|&a, &b| score(a).total_cmp(&score(b)))
            .map(|p| (p % d.width, p / d.width))
    };
    let mut out: Vec<(&'static str, (usize, usize))> = Vec::new();
    let picks: [(&'static str, Option<(usize, usize)>); 4] = [
        ("shadowed", best(&|p| s[p] - g[p])),
        ("glossy", best(&|p| g[p] - s[p])),
        ("mixed", best(&|p| s[p].min(g[p]))),
        ("centre", nearest_active(d, 0.5, 0.5)),
    ];
    for (name, c) in picks {
        if let Some(c) = c
            && !out.iter().any(|(_, o)| *o == c)
        {
            out.push((name, c));
        }
    }
    out
}

/// 4. Dimensionality of the raw T versus patch area at several centres (Figs. 5, 7).
pub(crate) fn dimensionality(
    sc: &Scene,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let d = &sc.dense;
    let side_max = d.width.min(d.height) / 2;
    // Sides in steps of about √2 (areas ×2): with powers of two alone the areas are 4× apart,
    // and the minimum of a flat curve cannot be located to better than that.
    let sides: Vec<usize> = [2usize, 3, 4, 6, 8, 11, 16, 23, 32]
        .into_iter()
        .filter(|&s| s <= side_max.max(2))
        .collect();
    let centres = region_centres(sc);
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut slopes = Vec::new();
    for (i, (region, c)) in centres.iter().enumerate() {
        let c = *c;
        let curve = analysis::dimensionality_vs_area(d, c, &sides, 0.9995)?;
        let slope = curve.slope.unwrap_or(f64::NAN);
        slopes.push(json!({ "region": region, "centre": [c.0, c.1], "slope": curve.slope }));
        series.push(
            Series::new(
                format!("{region} ({}, {}): slope {slope:.2}", c.0, c.1),
                curve
                    .points
                    .iter()
                    .map(|p| (p.area as f64, p.n as f64))
                    .collect(),
                Kind::LinePoints,
            )
            .colour(i),
        );
        for p in &curve.points {
            rows.push(vec![
                region.to_string(),
                c.0.to_string(),
                c.1.to_string(),
                p.size.to_string(),
                p.area.to_string(),
                p.n.to_string(),
                f(slope),
            ]);
        }
    }
    let plot = Plot {
        title: "dimensionality of T versus patch area (99.95 % energy)".into(),
        x_label: "patch area, active pixels".into(),
        y_label: "dimensionality n".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::UpperLeft),
        series,
    };
    save(
        out,
        "dimensionality",
        "Figs. 5, 7: dimensionality of the raw transport rows of square patches versus patch \
         area, log–log, around the most shadowed, the most glossy and the most mixed region \
         (classified from T itself) and the image centre; the paper predicts slope 1 for \
         glossy reflection and about ½ for cast shadows.",
        &plot,
        &[
            "region", "centre_x", "centre_y", "side", "area", "n", "slope",
        ],
        &rows,
        figures,
    )?;
    summary["dimensionality"] = json!(slopes);
    Ok(())
}

/// Flatland patch of Fig. 4: `p` pixels over a half-width `β`.
pub(crate) const FLATLAND_P: usize = 128;
/// Half-width of the Fig. 4 patch, radians.
pub(crate) const FLATLAND_BETA: f64 = 1.5;

/// Step 5, flatland: Toeplitz eigenvalues against the truncated DFT (Fig. 4) and
/// dimensionality versus β (Fig. 5).
pub(crate) fn flatland(
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let lobes = [
        ("phong s=50", FlatlandLobe::Phong { s: 50.0 }),
        ("step", FlatlandLobe::Step),
    ];
    let mut series = Vec::new();
    let mut rows = Vec::new();
    for (i, (name, lobe)) in lobes.iter().enumerate() {
        let s = analysis::flatland_spectrum(*lobe, FLATLAND_P, FLATLAND_BETA)?;
        let shown = 40.min(s.p);
        let norm = s.eigenvalues[0].max(f64::MIN_POSITIVE);
        series.push(
            Series::new(
                format!("{name}: Toeplitz eigenvalues"),
                (0..shown)
                    .map(|r| (r as f64 + 1.0, s.eigenvalues[r] / norm))
                    .collect(),
                Kind::Points,
            )
            .colour(2 * i),
        );
        series.push(
            Series::new(
                format!("{name}: truncated DFT (eq. 8)"),
                (0..shown)
                    .map(|r| (r as f64 + 1.0, s.dft[r] / norm))
                    .collect(),
                Kind::Line,
            )
            .colour(2 * i + 1),
        );
        for r in 0..s.p {
            rows.push(vec![
                name.to_string(),
                r.to_string(),
                f(s.eigenvalues[r]),
                f(s.dft[r]),
            ]);
        }
    }
    let plot = Plot {
        title: format!("flatland spectrum, p = {FLATLAND_P}, β = {FLATLAND_BETA} rad"),
        x_label: "index r + 1".into(),
        y_label: "λ_r / λ_0".into(),
        log_x: false,
        log_y: true,
        legend: None,
        series,
    };
    save(
        out,
        "flatland_spectrum",
        "Fig. 4: eigenvalues of the flatland Toeplitz covariance M against the truncated DFT \
         of g_k that Szegő's theorem predicts them by (eq. 8). For the step, g is linear over \
         the patch and the truncated sum collapses to one value (the rest are ≤ 0 and fall off \
         the log axis): eq. 8 does not predict the shadow spectrum at this size.",
        &plot,
        &["lobe", "r", "eigenvalue", "dft"],
        &rows,
        figures,
    )?;

    let betas: Vec<f64> = (0..9).map(|k| 0.05 * 1.5f64.powi(k)).collect();
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut slopes = json!({});
    for (i, (name, lobe)) in [
        ("phong s=50", FlatlandLobe::Phong { s: 50.0 }),
        ("phong s=200", FlatlandLobe::Phong { s: 200.0 }),
        ("step", FlatlandLobe::Step),
    ]
    .iter()
    .enumerate()
    {
        let c = analysis::flatland_dimensionality(*lobe, &betas, 64.0, 0.999)?;
        let slope = c.slope.unwrap_or(f64::NAN);
        slopes[*name] = json!(c.slope);
        series.push(
            Series::new(
                format!("{name}: slope {slope:.2}"),
                c.points.iter().map(|p| (p.size, p.n as f64)).collect(),
                Kind::LinePoints,
            )
            .colour(i),
        );
        for p in &c.points {
            rows.push(vec![
                name.to_string(),
                f(p.size),
                p.area.to_string(),
                p.n.to_string(),
                f(slope),
            ]);
        }
    }
    let plot = Plot {
        title: "flatland dimensionality versus patch half-width β (99.9 % energy)".into(),
        x_label: "β, radians".into(),
        y_label: "dimensionality n".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::UpperLeft),
        series,
    };
    save(
        out,
        "flatland_dimensionality",
        "Fig. 5: flatland dimensionality versus β for Phong s = 50, s = 200 and a step \
         (shadow), log–log with the fitted slopes.",
        &plot,
        &["lobe", "beta", "p", "n", "slope"],
        &rows,
        figures,
    )?;
    summary["flatland_slopes"] = slopes;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn refinement_fills_the_sides_between_the_minimums_neighbours() {
        let pt = |param: usize, cost: f64| compress::analysis::CostPoint {
            param,
            blocks: 1,
            n_global: 1,
            global_term_per_pixel: 0.0,
            pixel_term_per_pixel: 0.0,
            cost_per_pixel: cost,
            rel_error: 0.0,
        };
        let sweep = [
            pt(4, 9.0),
            pt(8, 5.0),
            pt(11, 4.0),
            pt(16, 4.5),
            pt(23, 6.0),
        ];
        assert_eq!(super::refinement_sides(&sweep), vec![9, 10, 12, 13, 14, 15]);
        // At an end of the sweep, the one neighbour there is.
        let sweep = [pt(2, 1.0), pt(3, 2.0), pt(4, 3.0)];
        assert_eq!(super::refinement_sides(&sweep), Vec::<usize>::new());
        let sweep = [pt(16, 3.0), pt(23, 1.0)];
        assert_eq!(
            super::refinement_sides(&sweep),
            (17..23).collect::<Vec<_>>()
        );
        assert!(super::refinement_sides(&[]).is_empty());
    }
    use super::*;

    #[test]
    fn pareto_front_keeps_only_improvements() {
        let pts = [(1.0, 0.5), (2.0, 0.6), (3.0, 0.1), (0.5, 0.9), (3.0, 0.05)];
        let front = pareto(&pts);
        assert_eq!(front, vec![true, false, false, true, true]);
    }

    #[test]
    fn study_resolutions_default_sort_and_dedup() {
        assert_eq!(study_resolutions(&[], false), vec![64, 128, 256]);
        assert_eq!(study_resolutions(&[], true), vec![32, 64]);
        assert_eq!(
            study_resolutions(&[512, 64, 256, 64, 128], false),
            vec![64, 128, 256, 512]
        );
        assert_eq!(study_cube(None, 16), 8);
        assert_eq!(study_cube(None, 4), 4);
        assert_eq!(study_cube(Some(12), 16), 12);
    }

    #[test]
    fn block_sides_bracket_the_optimum() {
        // √48 ≈ 6.9 → 8: its half and double.
        assert_eq!(block_sides_around(Some(48.0), 32, false), vec![4, 8, 16]);
        assert_eq!(block_sides_around(Some(48.0), 32, true), vec![8, 16]);
        // √300 ≈ 17.3 → 16 at the top of the range: the window shifts down.
        assert_eq!(block_sides_around(Some(300.0), 16, false), vec![4, 8, 16]);
        assert_eq!(block_sides_around(Some(300.0), 16, true), vec![8, 16]);
        assert_eq!(block_sides_around(Some(1e6), 16, true), vec![8, 16]);
        // A tiny p*: the window shifts up from 2.
        assert_eq!(block_sides_around(Some(1.0), 32, false), vec![2, 4, 8]);
        // Unknown or degenerate p*: around 8.
        assert_eq!(block_sides_around(None, 32, false), vec![4, 8, 16]);
        assert_eq!(
            block_sides_around(Some(f64::NAN), 32, false),
            vec![4, 8, 16]
        );
        // A range too small for three.
        assert_eq!(block_sides_around(Some(48.0), 2, false), vec![2]);
        assert_eq!(block_sides_around(Some(48.0), 5, false), vec![2, 4]);
    }

    #[test]
    fn block_areas_bin_by_quadtree_level() {
        let bins: Vec<u32> = [1, 3, 4, 15, 16, 63, 64, 255, 256, 1024]
            .into_iter()
            .map(area_bin)
            .collect();
        assert_eq!(bins, vec![0, 0, 1, 1, 2, 2, 3, 3, 4, 5]);
        assert_eq!(area_bin(0), 0);
    }

    #[test]
    fn predicted_ratio_is_two_mu_squared_per_doubling() {
        assert!((predicted_ratio(0.68, 128, 256) - 1.8496).abs() < 1e-12);
        assert!((predicted_ratio(0.5, 64, 128) - 1.0).abs() < 1e-12);
        // Two doublings at once: the square of one.
        let one = predicted_ratio(0.7, 64, 128);
        assert!((predicted_ratio(0.7, 64, 256) - one * one).abs() < 1e-12);
        // μ = 1 (no gain from subdividing): cost linear in pixels.
        assert!((predicted_ratio(1.0, 64, 128) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn shadow_and_gloss_are_read_off_t() {
        let cube = bake::Cubemap::new(4);
        let l = cube.lights();
        let n = glam::DVec3::Y;
        let mut t = vec![0f32; 3 * l];
        for j in 0..l {
            let w = cube.direction(j);
            let diffuse = n.dot(w).max(0.0) * cube.solid_angle(j);
            t[j] = diffuse as f32;
            // Pixel 1: every light with x > 0 is blocked.
            t[l + j] = if w.x > 0.0 { 0.0 } else { diffuse as f32 };
            // Pixel 2: a Phong lobe around +Y on top of the diffuse term.
            t[2 * l + j] = (diffuse * (1.0 + 10.0 * n.dot(w).max(0.0).powi(20))) as f32;
        }
        let sc = Scene {
            scene: bake::Scene::new(),
            settings: bake::BakeSettings {
                width: 3,
                height: 1,
                cube: 4,
                ..Default::default()
            },
            dense: compress::DenseSource {
                width: 3,
                height: 1,
                lights: l,
                t,
                mask: vec![true; 3],
            },
            albedo: vec![[1.0; 3]; 3],
            normal: vec![[0.0, 1.0, 0.0]; 3],
        };
        let (s, g) = shadow_and_gloss(&sc);
        assert!(s[0] == 0.0 && g[0] < 1e-5, "diffuse: {} {}", s[0], g[0]);
        assert!(
            (0.35..0.65).contains(&s[1]) && g[1] < 1e-5,
            "half shadowed: {} {}",
            s[1],
            g[1]
        );
        assert!(s[2] == 0.0 && g[2] > 0.5, "glossy: {} {}", s[2], g[2]);
    }
}
