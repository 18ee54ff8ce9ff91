//! Parameter setting (paper §5.1): the slope `s` of log n versus log p around sample points,
//! `μ = r^(−s)`, and the optimal patch size `p* = N (rμ − 1)/(1 − μ)` (eq. 27).

use rayon::prelude::*;

use crate::basis::GlobalBasis;
use crate::budget::Budget;
use crate::dense::gather_rows;
use crate::factor::value_tails;
use crate::project::project;
use crate::report::{MuEstimate, StageTimers};
use crate::row_cache::CachedRows;
use crate::tile::{Rect, active_in};
use crate::{CompressError, TransportSource};

/// Least-squares slope of `ln y` against `ln x` over the points with `x, y > 0`; `None` with
/// fewer than two distinct abscissae.
pub fn loglog_slope(points: &[(f64, f64)]) -> Option<f64> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let k = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / k;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / k;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 1e-12 {
        return None;
    }
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    Some(sxy / sxx)
}

/// `μ = r^(−s)` (paper §5.1).
pub fn mu_from_slope(slope: f64, r: f64) -> f64 {
    r.powf(-slope)
}

/// `p* = N (rμ − 1)/(1 − μ)` (paper eq. 27); `None` when `μ ≥ 1` (never split) and 0 when
/// `rμ ≤ 1` (always split down to the smallest block).
pub fn p_star(n_global: usize, mu: f64, r: f64) -> Option<f64> {
    if mu >= 1.0 {
        return None;
    }
    Some((n_global as f64 * (r * mu - 1.0) / (1.0 - mu)).max(0.0))
}

/// The patch area where the constant-μ cost model is cheapest: with `n ∝ p^s` (`μ = r^(−s)`,
/// the slope `s` of §5.1), the cost per pixel of blocks of `p` pixels is `n (1 + N/p)`, whose
/// minimum over `p` is at `p_opt = N (1 − s)/s`. `None` for `s ≤ 0` (no minimum: one block);
/// 0 for `s ≥ 1` (single pixels).
///
/// Eq. (27)'s `p*` is a different point of the same model: the area where a block and its `r`
/// children cost the same (`d = 0`). On a unimodal cost curve the cheapest block lies between
/// the children and that parent, `p*/r ≤ p_opt ≤ p*`, so `p*` overestimates the best fixed
/// block size by up to `r`. Unlike `p*`, `p_opt` does not depend on `r` (only on the slope).
pub fn p_opt(n_global: usize, slope: f64) -> Option<f64> {
    if !slope.is_finite() || slope <= 0.0 {
        return None;
    }
    Some((n_global as f64 * (1.0 - slope) / slope).max(0.0))
}

/// Mean patch areas and the scale-local `μ_k = Σ n(p_k) / Σ n(p_{k+1})` between consecutive
/// sides, summed over the centres that have every side: the sum weights each centre by its
/// dimensionality, as the cost does, and μ is taken at each scale instead of one slope for all.
/// `None` with fewer than two sides or a zero sum.
pub fn scale_local(points: &[Vec<(usize, usize)>]) -> Option<(Vec<f64>, Vec<f64>)> {
    let sides = points.iter().map(Vec::len).max().unwrap_or(0);
    let full: Vec<&Vec<(usize, usize)>> = points.iter().filter(|p| p.len() == sides).collect();
    if sides < 2 || full.is_empty() {
        return None;
    }
    let areas: Vec<f64> = (0..sides)
        .map(|k| full.iter().map(|c| c[k].0 as f64).sum::<f64>() / full.len() as f64)
        .collect();
    let sums: Vec<usize> = (0..sides)
        .map(|k| full.iter().map(|c| c[k].1).sum())
        .collect();
    if sums.contains(&0) {
        return None;
    }
    let mu = (0..sides - 1)
        .map(|k| sums[k] as f64 / sums[k + 1] as f64)
        .collect();
    Some((areas, mu))
}

/// `p*` where splitting stops paying, from the scale-local μ: for the split of a block of
/// `areas[k + 1]` pixels into children of `areas[k]`, eq. (27) gives `p*_k`, and the split pays
/// (`d > 0`) exactly when `areas[k + 1] > p*_k`. Going down from the largest block, the
/// answer is where `g = ln areas[k + 1] − ln p*_k` changes sign (interpolated linearly in
/// `ln p`); `p*_k` at the smallest scale when every split pays, at the largest when none does.
/// `r` is the branching the formula assumes (μ for r = 2 is `√μ₄`, the same slope).
pub fn p_star_scale_local(n_global: usize, areas: &[f64], mu4: &[f64], r: f64) -> Option<f64> {
    let k = mu4.len().min(areas.len().saturating_sub(1));
    if k == 0 {
        return None;
    }
    let star: Vec<f64> = (0..k)
        .map(|i| {
            let m = if r == 4.0 {
                mu4[i]
            } else {
                mu4[i].powf(r.ln() / 4f64.ln())
            };
            // μ ≥ 1: splitting never pays at this scale.
            p_star(n_global, m, r).unwrap_or(f64::INFINITY).max(1.0)
        })
        .collect();
    let g: Vec<f64> = (0..k).map(|i| areas[i + 1].ln() - star[i].ln()).collect();
    // From the top: the first scale (going down) whose split does not pay.
    for i in (0..k).rev() {
        if g[i] <= 0.0 {
            if i + 1 < k && g[i + 1] > 0.0 && star[i].is_finite() {
                // Crossing between the parents areas[i + 1] and areas[i + 2].
                let (x0, x1) = (areas[i + 1].ln(), areas[i + 2].ln());
                let t = -g[i] / (g[i + 1] - g[i]);
                return Some((x0 + t * (x1 - x0)).exp());
            }
            return star[i].is_finite().then_some(star[i]);
        }
    }
    Some(star[0])
}

/// Estimates μ from square patches of sides 4, 8, … up to `max_side` around `centres`, each
/// truncated to `budget`.
pub(crate) fn estimate_mu(
    source: &CachedRows<'_>,
    basis: &GlobalBasis,
    centres: &[u32],
    max_side: usize,
    budget: Budget,
    active_count: usize,
    timers: &StageTimers,
) -> Result<MuEstimate, CompressError> {
    let (w, h) = (source.width() as u32, source.height() as u32);
    let mut est = MuEstimate {
        centres: centres.to_vec(),
        ..Default::default()
    };
    let mut slopes = Vec::new();
    let clip = |cx: u32, cy: u32, side: u32| {
        let x0 = cx.saturating_sub(side / 2).min(w.saturating_sub(side));
        let y0 = cy.saturating_sub(side / 2).min(h.saturating_sub(side));
        Rect {
            x0,
            y0,
            w: side.min(w),
            h: side.min(h),
        }
    };
    // The centres in parallel: each one's projection is parallel already, but its patches'
    // eigenvalue problems barely are.
    // Results in centre order, so neither the estimate nor which error is reported (the first
    // centre's that failed) depends on the schedule.
    let patches: Vec<Vec<u32>> = centres
        .iter()
        .map(|&c| active_in(source, clip(c % w, c / w, max_side as u32)))
        .collect();
    // The patches overlap where centres are close: their rows are traced once, up front (a
    // failing row is reported as the first one of the patches in centre order that fails).
    source.prefetch(&patches.concat(), &timers.rows)?;
    let per_centre = centres
        .par_iter()
        .zip(&patches)
        .map(|(&c, pixels)| -> Result<_, CompressError> {
            let (cx, cy) = (c % w, c / w);
            let (x, _) = project(source, pixels, basis, timers)?;
            let x = x.as_ref();
            let mut pts = Vec::new();
            // From 4 × 4 up: at 2 × 2, n sits on its floor (ω_H of eq. 12) and flattens the slope.
            let mut side = 4u32.min(max_side as u32);
            while side as usize <= max_side {
                let r = clip(cx, cy, side);
                let rows: Vec<usize> = pixels
                    .iter()
                    .enumerate()
                    .filter(|&(_, &p)| r.contains(p % w, p / w))
                    .map(|(i, _)| i)
                    .collect();
                if !rows.is_empty() {
                    let xr = gather_rows(x, &rows);
                    // Only the dimensionality: the spectrum's values, no vectors.
                    let n = budget.vectors(&value_tails(xr.as_ref())?, rows.len());
                    pts.push((rows.len(), n));
                }
                side *= 2;
            }
            let fp: Vec<(f64, f64)> = pts.iter().map(|&(p, n)| (p as f64, n as f64)).collect();
            // Weighted by the centre's largest dimensionality: the complex patches dominate the
            // cost, and the optimal size is set where the cost is.
            let slope = loglog_slope(&fp)
                .map(|s| (s, pts.iter().map(|&(_, n)| n).max().unwrap_or(0) as f64));
            Ok((pts, slope))
        })
        .collect::<Vec<_>>();
    for r in per_centre {
        let (pts, slope) = r?;
        slopes.extend(slope);
        est.points.push(pts);
    }
    if !slopes.is_empty() {
        let total: f64 = slopes.iter().map(|w| w.1).sum();
        let s = slopes.iter().map(|&(s, w)| s * w).sum::<f64>() / total.max(f64::MIN_POSITIVE);
        est.slope = Some(s);
        let (m4, m2) = (mu_from_slope(s, 4.0), mu_from_slope(s, 2.0));
        est.mu = Some(m4);
        est.mu_binary = Some(m2);
        est.p_star = p_star(basis.n(), m4, 4.0);
        est.p_star_binary = p_star(basis.n(), m2, 2.0);
        est.p_opt = p_opt(basis.n(), s);
    }
    // The scale-local form ([`scale_local`], [`p_star_scale_local`]) is not used for the
    // reported p*: on the synthetic bench scene it moved p* further from the best fixed block.
    est.predicted_clusters = est
        .p_star_binary
        .map(|p| ((active_count as f64 / p.max(1.0)).round() as usize).max(1));
    Ok(est)
}
