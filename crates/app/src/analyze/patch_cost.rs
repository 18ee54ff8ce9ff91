//! Cost versus patch size for fixed blocks and CPCA (paper Fig. 9a, b): both terms of the cost
//! apart, with the predicted optimum p* and p_opt marked.

use std::path::Path;

use compress::analysis::{self, CostPoint};
use compress::{CompressReport, CompressSettings, Method};
use plotters::chart::SeriesLabelPosition;
use serde_json::{Value, json};

use super::compression::compress_model;
use super::figure::{Figures, f, save};
use super::plot::{Kind, Plot, Series};
use super::{AnalyzeArgs, Scene};

/// Block sides of the coarse sweep, in steps of about √2 (areas ×2): with powers of two alone
/// the areas are 4× apart, and the minimum of a flat curve cannot be located to better than
/// that.
pub(crate) const SIDES: [usize; 9] = [2, 3, 4, 6, 8, 11, 16, 23, 32];

/// The block sides strictly between the neighbours of the cheapest point of a sweep (sorted
/// by side) that the sweep does not have yet.
pub(crate) fn refinement_sides(points: &[CostPoint]) -> Vec<usize> {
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

/// `summary.json`'s `estimate`: the μ / p* estimate of the adaptive run at ε = 0.05.
fn estimate_summary(rep: &CompressReport) -> Value {
    let est = &rep.estimate;
    json!({
        "slope": est.slope, "mu": est.mu, "mu_binary": est.mu_binary,
        "p_star": est.p_star, "p_star_binary": est.p_star_binary, "p_opt": est.p_opt,
        "N": rep.n_global, "adaptive_cost_per_pixel": rep.cost_per_pixel,
        "adaptive_blocks": rep.blocks,
        "adaptive_mean_patch": rep.active_pixels as f64 / rep.blocks.max(1) as f64,
    })
}

/// Fixed blocks at the coarse sides, then (unless `quick`) every side between the coarse
/// minimum's neighbours: the √2 steps only bracket the minimum (areas 2× apart), and eq. 27's p*
/// is to be compared with the best area.
fn block_sweep(
    d: &compress::DenseSource,
    cs: &CompressSettings,
    quick: bool,
) -> anyhow::Result<Vec<CostPoint>> {
    let side_max = d.width.min(d.height);
    let sides: Vec<usize> = SIDES
        .into_iter()
        .filter(|&s| s <= side_max && (!quick || s <= 16))
        .collect();
    let mut blocks = analysis::cost_vs_block_size(d, cs, &sides)?;
    if !quick {
        let refine = refinement_sides(&blocks);
        blocks.extend(analysis::cost_vs_block_size(d, cs, &refine)?);
        blocks.sort_by_key(|c| c.param);
    }
    Ok(blocks)
}

/// CPCA with cluster counts of mean cluster sizes 512 … 8 pixels (256 … 16 when `quick`).
fn cpca_sweep(
    d: &compress::DenseSource,
    cs: &CompressSettings,
    active: usize,
    quick: bool,
) -> anyhow::Result<Vec<CostPoint>> {
    let mut counts: Vec<usize> = (if quick {
        vec![256, 64, 16]
    } else {
        vec![512, 128, 32, 8]
    })
    .into_iter()
    .map(|p| (active / p).max(1))
    .collect();
    counts.dedup();
    Ok(analysis::cost_vs_clusters(d, cs, &counts)?)
}

/// One sweep's figure: total cost and both terms against mean patch area, p* and p_opt marked.
fn cost_figure(
    out: &Path,
    figures: &mut Figures,
    (stem, name, caption): (&str, &str, &str),
    pts: &[CostPoint],
    active: usize,
    p_star: Option<f64>,
    p_opt: Option<f64>,
) -> anyhow::Result<()> {
    let area = |c: &CostPoint| active as f64 / c.blocks.max(1) as f64;
    let line = |sel: fn(&CostPoint) -> f64| -> Vec<(f64, f64)> {
        pts.iter().map(|c| (area(c), sel(c))).collect()
    };
    let mut series = vec![
        Series::new("total", line(|c| c.cost_per_pixel), Kind::LinePoints),
        Series::new("n·N / P", line(|c| c.global_term_per_pixel), Kind::Line).colour(0),
        Series::new("n·p / P", line(|c| c.pixel_term_per_pixel), Kind::Line).colour(1),
    ];
    if let Some(ps) = p_star {
        series.push(Series::new(format!("p* = {ps:.0}"), vec![(ps, 0.0)], Kind::VLine).colour(2));
    }
    if let Some(po) = p_opt {
        series
            .push(Series::new(format!("p_opt = {po:.0}"), vec![(po, 0.0)], Kind::VLine).colour(3));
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
                p_opt.map_or("nan".into(), f),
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
    save(out, stem, caption, &plot, &header, &rows, figures)
}

/// The cheapest point of a sweep with the predictions beside it (for fixed blocks, against the
/// block area B² as well).
fn cheapest(
    stem: &str,
    pts: &[CostPoint],
    active: usize,
    p_star: Option<f64>,
    p_opt: Option<f64>,
) -> Option<Value> {
    let m = pts
        .iter()
        .min_by(|a, b| a.cost_per_pixel.total_cmp(&b.cost_per_pixel))?;
    let b2 = (stem == "cost_blocks").then(|| (m.param * m.param) as f64);
    Some(json!({
        "param": m.param, "mean_patch": active as f64 / m.blocks.max(1) as f64,
        "cost_per_pixel": m.cost_per_pixel,
        "p_star": p_star, "p_opt": p_opt, "block_area": b2,
        "p_star_over_block_area": p_star.zip(b2).map(|(p, b)| p / b),
        "p_opt_over_block_area": p_opt.zip(b2).map(|(p, b)| p / b),
    }))
}

/// Cost versus patch size for fixed blocks and CPCA (Fig. 9a, b), both terms, p* marked.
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
    summary["estimate"] = estimate_summary(&rep);
    let cs = CompressSettings {
        tolerance: 0.05,
        ..Default::default()
    };
    let active = rep.active_pixels.max(1);
    let blocks = block_sweep(d, &cs, args.quick)?;
    let cpca = cpca_sweep(d, &cs, active, args.quick)?;
    let mut best = json!({});
    for (text, pts, p_star) in [
        (
            (
                "cost_blocks",
                "fixed blocks",
                "Fig. 9a: cost per pixel of fixed B×B blocks (B in steps of about √2, then \
                 every B between the cheapest one's neighbours) versus mean \
                 patch area, the global-to-local term n·N (blue) and the local-to-pixel term \
                 n·p (red) apart; eq. 27's p* (green, quadtree μ: where a block and its four \
                 children cost the same) and p_opt = N(1 − s)/s (orange: the minimum of the \
                 same constant-μ cost model, between p*/4 and p*).",
            ),
            &blocks,
            est.p_star,
        ),
        (
            (
                "cost_cpca",
                "CPCA",
                "Fig. 9b: the same for CPCA with K clusters (mean cluster size P/K), p* from \
                 the binary μ, and p_opt (the same for any r).",
            ),
            &cpca,
            est.p_star_binary,
        ),
    ] {
        cost_figure(out, figures, text, pts, active, p_star, est.p_opt)?;
        if let Some(b) = cheapest(text.0, pts, active, p_star, est.p_opt) {
            best[text.0] = b;
        }
    }
    summary["cost_vs_patch"] = best;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refinement_fills_the_sides_between_the_minimums_neighbours() {
        let pt = |param: usize, cost: f64| CostPoint {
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
        assert_eq!(refinement_sides(&sweep), vec![9, 10, 12, 13, 14, 15]);
        // At an end of the sweep, the one neighbour there is.
        let sweep = [pt(2, 1.0), pt(3, 2.0), pt(4, 3.0)];
        assert_eq!(refinement_sides(&sweep), Vec::<usize>::new());
        let sweep = [pt(16, 3.0), pt(23, 1.0)];
        assert_eq!(refinement_sides(&sweep), (17..23).collect::<Vec<_>>());
        assert!(refinement_sides(&[]).is_empty());
    }
}
