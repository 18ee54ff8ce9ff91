//! The flatland model of paper §2.1: Toeplitz eigenvalues against the truncated DFT (Fig. 4)
//! and dimensionality versus the patch half-width β (Fig. 5).

use std::path::Path;

use compress::analysis::{self, FlatlandLobe};
use plotters::chart::SeriesLabelPosition;
use serde_json::{Value, json};

use super::figure::{Figures, f, save};
use super::plot::{Kind, Plot, Series};

/// Flatland patch of Fig. 4: `p` pixels over a half-width `β`.
pub(crate) const FLATLAND_P: usize = 128;
/// Half-width of the Fig. 4 patch, radians.
pub(crate) const FLATLAND_BETA: f64 = 1.5;

/// Fig. 4: the Toeplitz spectrum of a Phong lobe and of a step against eq. 8's DFT.
fn spectrum_figure(out: &Path, figures: &mut Figures) -> anyhow::Result<()> {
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
    )
}

/// Fig. 5: dimensionality versus β for two Phong lobes and a step; returns the fitted slopes.
fn dimensionality_figure(out: &Path, figures: &mut Figures) -> anyhow::Result<Value> {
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
    Ok(slopes)
}

/// Flatland: Toeplitz eigenvalues against the truncated DFT (Fig. 4) and dimensionality versus
/// β (Fig. 5).
pub(crate) fn flatland(
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    spectrum_figure(out, figures)?;
    summary["flatland_slopes"] = dimensionality_figure(out, figures)?;
    Ok(())
}
