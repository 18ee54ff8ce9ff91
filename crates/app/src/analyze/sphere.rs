//! The 3D step of the theory (paper §2.2, Fig. 6): eigenvalues of the covariance M on a
//! spherical cap against the Legendre coefficients of the stretched g, and the approximate scale
//! theorem for Legendre coefficients.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::path::Path;

use compress::analysis::sphere::{self, CapSpectrum, ScaleCheck};
use serde_json::{Value, json};

use super::figure::{Figures, f, save};
use super::plot::{Kind, Plot, Series};

/// Phong exponent of Fig. 6a, b.
const SPECTRUM_EXPONENT: f64 = 100.0;
/// Phong exponents of Fig. 6c, d.
const SCALE_EXPONENTS: [f64; 2] = [50.0, 200.0];
/// Degrees computed; the plots stop where a curve falls below [`FLOOR`].
const LMAX: usize = 60;
/// Smallest value plotted, relative to the first: below about 10⁻¹³ the coefficients are the
/// rounding of their quadrature.
const FLOOR: f64 = 1e-12;
/// The 0.1 % bandwidth of the paper's footnote 6.
const BANDWIDTH_FRACTION: f64 = 1e-3;

/// `(l, v_l / norm)` while `v_l / norm ≥ FLOOR`.
fn curve(v: &[f64], norm: f64) -> Vec<(f64, f64)> {
    v.iter()
        .map(|x| x / norm)
        .take_while(|&x| x >= FLOOR)
        .enumerate()
        .map(|(l, x)| (l as f64, x))
        .collect()
}

/// Leading values of `v` at least [`BANDWIDTH_FRACTION`] of `v[0]`.
fn bandwidth(v: &[f64]) -> usize {
    v.iter()
        .take_while(|&&x| x >= BANDWIDTH_FRACTION * v[0])
        .count()
}

/// The measured agreement of one cap, for the summary and the caption.
fn spectrum_summary(c: &CapSpectrum) -> Value {
    let lambda0 = c.eigenvalues[0];
    let worst = c
        .radial
        .iter()
        .zip(&c.coefficients)
        .map(|(e, k)| (e - k).abs() / lambda0)
        .fold(0.0, f64::max);
    let (be, bc) = (bandwidth(&c.radial), bandwidth(&c.coefficients));
    let above = c
        .eigenvalues
        .iter()
        .take_while(|&&e| e >= BANDWIDTH_FRACTION * lambda0)
        .count();
    json!({
        "beta": c.beta, "s": c.s, "lambda0": lambda0,
        "c0_over_lambda0": c.coefficients[0] / lambda0,
        "max_abs_diff_over_lambda0": worst,
        "bandwidth_radial": be, "bandwidth_coefficients": bc,
        "radial_over_coefficient_at_bandwidth":
            bc.checked_sub(1).map(|l| c.radial[l] / c.coefficients[l]),
        "eigenvalues_above_0.1%": above,
        "coefficients_above_0.1%_times_2l+1": bc * bc,
    })
}

/// The index line of Fig. 6a, b: what the paper shows and what `stats` measured.
fn spectrum_caption(stats: &[Value]) -> String {
    format!(
        "Fig. 6a, b (Phong s = {SPECTRUM_EXPONENT}): the paper shows the eigenvalues of M on a cap of \
         half-angle β = π/4, π/2 matching the Legendre coefficients of g stretched from [0, β] \
         to [0, π]. We get the radially symmetric (m = 0) eigenvalues against β′² G_l \
         (β′ = β/π, the stretch's area Jacobian): c_0/λ_0 = {} and {}, every l within {} and \
         {} of λ_0, 0.1 % bandwidths {} and {} against {} and {}; past those the eigenvalues \
         fall more slowly. Over all m, {} and {} eigenvalues exceed 0.1 % of λ_0, against {} \
         and {} from the coefficients counted 2l + 1 times.",
        fmt3(&stats[0]["c0_over_lambda0"]),
        fmt3(&stats[1]["c0_over_lambda0"]),
        fmt3(&stats[0]["max_abs_diff_over_lambda0"]),
        fmt3(&stats[1]["max_abs_diff_over_lambda0"]),
        stats[0]["bandwidth_radial"],
        stats[1]["bandwidth_radial"],
        stats[0]["bandwidth_coefficients"],
        stats[1]["bandwidth_coefficients"],
        stats[0]["eigenvalues_above_0.1%"],
        stats[1]["eigenvalues_above_0.1%"],
        stats[0]["coefficients_above_0.1%_times_2l+1"],
        stats[1]["coefficients_above_0.1%_times_2l+1"],
    )
}

/// Fig. 6a, b: `λ_l⁽⁰⁾` against `β′² G_l(β)` for β = π/4 and π/2.
fn spectrum_figure(out: &Path, figures: &mut Figures) -> anyhow::Result<Vec<Value>> {
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut stats = Vec::new();
    for (i, (name, beta)) in [("β = π/4", FRAC_PI_4), ("β = π/2", FRAC_PI_2)]
        .into_iter()
        .enumerate()
    {
        let c = sphere::cap_spectrum(SPECTRUM_EXPONENT, beta, LMAX)?;
        let lambda0 = c.eigenvalues[0];
        series.push(
            Series::new(
                format!("{name}: eigenvalues of M (m = 0)"),
                curve(&c.radial, lambda0),
                Kind::Points,
            )
            .colour(2 * i),
        );
        series.push(
            Series::new(
                format!("{name}: β'² G_l of the stretched g"),
                curve(&c.coefficients, lambda0),
                Kind::Line,
            )
            .colour(2 * i + 1),
        );
        for (l, (e, k)) in c.radial.iter().zip(&c.coefficients).enumerate() {
            rows.push(vec![f(beta), l.to_string(), f(*e), f(*k)]);
        }
        stats.push(spectrum_summary(&c));
    }
    let plot = Plot {
        title: format!("cap spectrum, Phong s = {SPECTRUM_EXPONENT}"),
        x_label: "l".into(),
        y_label: "value / λ_0".into(),
        log_x: false,
        log_y: true,
        legend: None,
        series,
    };
    let caption = spectrum_caption(&stats);
    save(
        out,
        "sh_spectrum",
        &caption,
        &plot,
        &["beta", "l", "eigenvalue_m0", "coefficient"],
        &rows,
        figures,
    )?;
    Ok(stats)
}

/// A summary number to three significant digits.
fn fmt3(v: &Value) -> String {
    v.as_f64().map_or("?".into(), |x| format!("{x:.3}"))
}

/// Degrees `l ≥ 20` where both coefficients of `c` are above [`FLOOR`] of `G_0`.
fn high_degrees(c: &ScaleCheck) -> impl Iterator<Item = usize> + '_ {
    let g0 = c.original[0];
    (20..=LMAX).take_while(move |&l| c.original[l].min(c.stretched[l]) >= FLOOR * g0)
}

/// `(min, max)` of `num_l / den_l` over the [`high_degrees`], `None` when there are none.
fn ratio_range(c: &ScaleCheck, num: &[f64], den: &[f64]) -> Option<(f64, f64)> {
    high_degrees(c)
        .map(|l| num[l] / den[l])
        .fold(None, |acc, r| match acc {
            None => Some((r, r)),
            Some((a, b)) => Some((r.min(a), r.max(b))),
        })
}

/// The measured agreement of one exponent, for the summary and the caption.
fn scale_summary(c: &ScaleCheck) -> Value {
    let to_2l = ratio_range(c, &c.stretched, &c.original);
    let to_half = ratio_range(c, &c.stretched, &c.half_step);
    json!({
        "s": c.s, "ratio_at_0": c.stretched[0] / c.original[0],
        "degrees_from_20": high_degrees(c).count(),
        "ratio_min": to_2l.map(|r| r.0), "ratio_max": to_2l.map(|r| r.1),
        "half_step_ratio_min": to_half.map(|r| r.0), "half_step_ratio_max": to_half.map(|r| r.1),
    })
}

/// The index line of Fig. 6c, d: what the paper shows and what `stats` measured.
fn scale_caption(stats: &[Value]) -> String {
    let range = |v: &Value, key: &str| match (
        v[format!("{key}min")].as_f64(),
        v[format!("{key}max")].as_f64(),
    ) {
        (Some(a), Some(b)) => format!("{a:.2} to {b:.2}"),
        _ => "–".into(),
    };
    let at_20 = |v: &Value| {
        let s = v["s"].as_f64().unwrap_or(f64::NAN);
        match v["degrees_from_20"].as_u64() {
            Some(0) | None => format!("s = {s} is not resolved"),
            Some(n) => format!(
                "s = {s} gives {} over {n} degrees, {} against √(G_2l G_2l+1)",
                range(v, "ratio_"),
                range(v, "half_step_ratio_")
            ),
        }
    };
    format!(
        "Fig. 6c, d: the paper shows G′_l of g′ = 2g(2θ) matching G_2l at large l, for two \
         Phong exponents; that g′ is the narrower one, whose coefficients spread the other way \
         (G′_2l against G_l), so we plot the twice wider g′(θ) = g(θ/2) with the area Jacobian \
         ¼. We get ¼G′_l / G_2l = {} and {} at l = 0; for l ≥ 20 (down to 10⁻¹² G_0) {} and {}: \
         ¼G′_l follows degree 2l + ½ more closely than 2l.",
        fmt3(&stats[0]["ratio_at_0"]),
        fmt3(&stats[1]["ratio_at_0"]),
        at_20(&stats[0]),
        at_20(&stats[1]),
    )
}

/// Fig. 6c, d: `¼ G′_l` of `g′(θ) = g(θ/2)` against `G_{2l}` for Phong s = 50 and 200.
fn scale_figure(out: &Path, figures: &mut Figures) -> anyhow::Result<Vec<Value>> {
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut stats = Vec::new();
    for (i, s) in SCALE_EXPONENTS.into_iter().enumerate() {
        let c = sphere::scale_check(s, LMAX)?;
        let g0 = c.original[0];
        series.push(
            Series::new(
                format!("s = {s}: G_2l"),
                curve(&c.original, g0),
                Kind::Points,
            )
            .colour(2 * i),
        );
        series.push(
            Series::new(
                format!("s = {s}: ¼ G'_l, g'(θ) = g(θ/2)"),
                curve(&c.stretched, g0),
                Kind::Line,
            )
            .colour(2 * i + 1),
        );
        for l in 0..=LMAX {
            rows.push(vec![
                s.to_string(),
                l.to_string(),
                f(c.original[l]),
                f(c.stretched[l]),
                f(c.half_step[l]),
            ]);
        }
        stats.push(scale_summary(&c));
    }
    let plot = Plot {
        title: "scale theorem for Legendre coefficients".into(),
        x_label: "l".into(),
        y_label: "coefficient / G_0".into(),
        log_x: false,
        log_y: true,
        legend: None,
        series,
    };
    let caption = scale_caption(&stats);
    save(
        out,
        "sh_scale",
        &caption,
        &plot,
        &["s", "l", "G_2l", "quarter_G_prime_l", "G_2l_half_step"],
        &rows,
        figures,
    )?;
    Ok(stats)
}

/// The 3D theory of §2.2: Fig. 6a, b and Fig. 6c, d.
pub(crate) fn sphere(out: &Path, summary: &mut Value, figures: &mut Figures) -> anyhow::Result<()> {
    summary["sh_spectrum"] = json!(spectrum_figure(out, figures)?);
    summary["sh_scale"] = json!(scale_figure(out, figures)?);
    Ok(())
}
