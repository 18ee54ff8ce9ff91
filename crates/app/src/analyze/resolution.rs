//! Cost versus resolution (paper Fig. 9c–e): the scene re-baked at several image sides, the
//! minimum cost at each against the predicted (2μ)² per doubling, and the adaptive quadtree's
//! block-size histograms.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use compress::{CompressReport, Method};
use plotters::chart::SeriesLabelPosition;
use serde_json::{Value, json};

use super::compression::compress_model;
use super::figure::{Figures, f, save};
use super::plot::{Kind, Plot, Series};
use super::{AnalyzeArgs, Scene};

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

/// What the study gathers over the resolutions for its three figures.
#[derive(Default)]
struct Study {
    /// Every compression tried: `cost_resolution.csv`.
    cand_rows: Vec<Vec<String>>,
    /// Adaptive block areas per bin: `block_sizes.csv`.
    hist_rows: Vec<Vec<String>>,
    /// Cost against mean patch area, per resolution.
    curves: Vec<Series>,
    /// Block-area histograms, per resolution.
    hists: Vec<Series>,
    /// The minimum of each resolution.
    rows: Vec<StudyRow>,
}

/// The cheapest compression of one resolution so far: (method, total cost, cost per pixel, N).
type Best = Option<(String, u64, f64, usize)>;

/// One image side `r` (`h` high) of the study, its T traced in `d`.
struct Side<'a> {
    r: usize,
    h: usize,
    /// Index of the side in the study, its colour.
    index: usize,
    d: &'a compress::DenseSource,
}

impl Study {
    /// Records a compression of `side` as a candidate; returns its mean patch area.
    fn consider(
        &mut self,
        side: &Side,
        best: &mut Best,
        name: String,
        rep: &CompressReport,
    ) -> f64 {
        let mean_p = rep.active_pixels as f64 / rep.blocks.max(1) as f64;
        self.cand_rows.push(vec![
            side.r.to_string(),
            name.clone(),
            f(mean_p),
            rep.cost_total.to_string(),
            f(rep.cost_per_pixel),
            rep.n_global.to_string(),
            f(rep.rel_error),
        ]);
        if best.as_ref().is_none_or(|b| rep.cost_total < b.1) {
            *best = Some((name, rep.cost_total, rep.cost_per_pixel, rep.n_global));
        }
        mean_p
    }

    /// The adaptive quadtree at `side`, with its block-area histogram; its binary μ and `p*`.
    fn adaptive(
        &mut self,
        sc: &Scene,
        side: &Side,
        best: &mut Best,
        say: &dyn Fn(String),
    ) -> (Option<f64>, Option<f64>) {
        let (r, h, ri) = (side.r, side.h, side.index);
        let (model, rep) = match compress_model(sc, side.d, 0.05, Method::Adaptive, 4) {
            Ok(x) => x,
            Err(e) => {
                say(format!("  skipped adaptive at {r}×{h}: {e}"));
                return (None, None);
            }
        };
        let mean_p = self.consider(side, best, "adaptive".into(), &rep);
        self.curves.push(
            Series::new(
                format!("{r}×{h} adaptive"),
                vec![(mean_p, rep.cost_total as f64)],
                Kind::Points,
            )
            .colour(ri),
        );
        // Bins [4^k, 4^(k+1)): one per quadtree level (blocks the mask clips fall into the bin
        // below their square's).
        let mut bins = BTreeMap::<u32, usize>::new();
        for b in &model.blocks {
            *bins.entry(area_bin(b.p)).or_default() += 1;
        }
        let total = model.blocks.len().max(1) as f64;
        self.hists.push(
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
            self.hist_rows.push(vec![
                r.to_string(),
                (1u64 << (2 * k)).to_string(),
                (1u64 << (2 * k + 2)).to_string(),
                c.to_string(),
            ]);
        }
        (rep.estimate.mu_binary, rep.estimate.p_star)
    }

    /// Fixed blocks at a few sides around the optimum at `side`. The μ estimate does not depend
    /// on the method: it is taken from the blocks when the quadtree failed (`estimate` is
    /// `(None, _)`).
    fn fixed_blocks(
        &mut self,
        sc: &Scene,
        args: &AnalyzeArgs,
        side: &Side,
        best: &mut Best,
        estimate: &mut (Option<f64>, Option<f64>),
        say: &dyn Fn(String),
    ) {
        let (r, h) = (side.r, side.h);
        let mut curve = Vec::new();
        let max_side = (r.min(h) / 2).min(MAX_STUDY_BLOCK);
        for b in block_sides_around(estimate.1, max_side, args.quick) {
            let m = Method::Blocks(b);
            let centres = if estimate.0.is_none() { 4 } else { 0 };
            match compress_model(sc, side.d, 0.05, m, centres) {
                Ok((_, rep)) => {
                    if estimate.0.is_none() {
                        *estimate = (rep.estimate.mu_binary, rep.estimate.p_star);
                    }
                    let mean_p = self.consider(side, best, m.to_string(), &rep);
                    curve.push((mean_p, rep.cost_total as f64));
                }
                Err(e) => say(format!("  skipped {m} at {r}×{h}: {e}")),
            }
        }
        self.curves.push(
            Series::new(format!("{r}×{h} fixed blocks"), curve, Kind::LinePoints)
                .colour(side.index),
        );
    }

    /// Re-bakes (unless it is the model's own) and compresses image side `r`.
    fn resolution(
        &mut self,
        sc: &Scene,
        args: &AnalyzeArgs,
        (ri, r): (usize, usize),
        cube: usize,
        say: &dyn Fn(String),
    ) -> anyhow::Result<()> {
        let (base_w, base_h) = (sc.settings.width as usize, sc.settings.height as usize);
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
        let side = Side { r, h, index: ri, d };
        let active = d.mask.iter().filter(|&&m| m).count();
        let mut best = None;
        let mut estimate = self.adaptive(sc, &side, &mut best, say);
        self.fixed_blocks(sc, args, &side, &mut best, &mut estimate, say);
        let Some((bm, cost, cpp, n)) = best else {
            say(format!("  {r}×{h}: no compression succeeded"));
            return Ok(());
        };
        let row = StudyRow {
            res: r,
            height: h,
            active,
            best: bm,
            cost_total: cost,
            cost_per_pixel: cpp,
            n_global: n,
            mu_binary: estimate.0,
            p_star: estimate.1,
            seconds: t_r.elapsed().as_secs_f64(),
        };
        say(self.progress_line(&row));
        self.rows.push(row);
        Ok(())
    }

    /// The progress line of `row`, with the step from the previous resolution beside its
    /// prediction.
    fn progress_line(&self, row: &StudyRow) -> String {
        let step = self.rows.last().map(|p| {
            let measured = row.cost_total as f64 / p.cost_total as f64;
            let predicted = p.mu_binary.map(|m| predicted_ratio(m, p.res, row.res));
            (measured, predicted)
        });
        format!(
            "  {}×{}: {} active pixels, minimum cost {} ({}, {:.1}/px, N = {}), μ = {}{} \
             [{:.1} s]",
            row.res,
            row.height,
            row.active,
            row.cost_total,
            row.best,
            row.cost_per_pixel,
            row.n_global,
            row.mu_binary.map_or("?".into(), |m| format!("{m:.2}")),
            step.map_or(String::new(), |(me, pr)| format!(
                ", ×{me:.2} over the previous size against (2μ)² = {} predicted",
                pr.map_or("?".into(), |p| format!("{p:.2}"))
            )),
            row.seconds
        )
    }
}

/// Fig. 9c: the cost of every candidate against mean patch area, one colour per resolution.
fn candidates_figure(
    curves: Vec<Series>,
    cand_rows: &[Vec<String>],
    cube: usize,
    rebake: &str,
    out: &Path,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let plot = Plot {
        title: format!("total cost versus patch size at each resolution (ε = 0.05, R = {cube})"),
        x_label: "mean patch area p, pixels".into(),
        y_label: "total multiply-adds Σ n_i (N + p_i)".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::LowerRight),
        series: curves,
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
        cand_rows,
        figures,
    )
}

/// Fig. 9c summarised: the minimum cost per resolution against the predicted steps; returns
/// `summary.json`'s ratios.
fn scaling_figure(
    rows: &[StudyRow],
    cube: usize,
    rebake: &str,
    out: &Path,
    figures: &mut Figures,
) -> anyhow::Result<Vec<Value>> {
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
    Ok(ratios)
}

/// Fig. 9d, e: the adaptive quadtree's block-area histogram per resolution.
fn histogram_figure(
    hists: Vec<Series>,
    hist_rows: &[Vec<String>],
    rebake: &str,
    out: &Path,
    figures: &mut Figures,
) -> anyhow::Result<()> {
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
        hist_rows,
        figures,
    )
}

/// The minimum cost at several resolutions against the predicted (2μ)² per doubling (Fig. 9c),
/// and the adaptive block-size histograms (Fig. 9d, e).
pub(crate) fn cost_vs_resolution(
    sc: &Scene,
    args: &AnalyzeArgs,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
    say: &dyn Fn(String),
) -> anyhow::Result<()> {
    let cube = study_cube(args.scaling_cube, sc.settings.cube);
    let mut study = Study::default();
    for r in study_resolutions(&args.resolutions, args.quick)
        .into_iter()
        .enumerate()
    {
        study.resolution(sc, args, r, cube, say)?;
    }
    let rebake = if cube == sc.settings.cube {
        format!("re-baked at the model's cube R = {cube}")
    } else {
        format!(
            "re-baked at a smaller cube R = {cube} ({} lights; the model has R = {}) to keep \
             the study affordable",
            bake::Cubemap::new(cube).lights(),
            sc.settings.cube
        )
    };
    let Study {
        cand_rows,
        hist_rows,
        curves,
        hists,
        rows,
    } = study;
    candidates_figure(curves, &cand_rows, cube, &rebake, out, figures)?;
    let ratios = scaling_figure(&rows, cube, &rebake, out, figures)?;
    histogram_figure(hists, &hist_rows, &rebake, out, figures)?;
    summary["scaling"] = json!({ "cube": cube, "ratios": ratios });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
