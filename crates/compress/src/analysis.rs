//! Analysis data for `relight analyze` (docs/design.md §5.6): dimensionality versus patch area
//! (paper Figs. 5, 7), cost versus block size and cluster count (Fig. 9a, b), and the flatland
//! model of §2.1 (Toeplitz eigenvalues versus the truncated DFT of eq. 8, Fig. 4), and in
//! [`sphere`] its 3D step of §2.2 (cap eigenvalues versus Legendre coefficients, Fig. 6).
//!
//! Everything here is a pure function of its inputs; plotting is the caller's business.

pub mod sphere;

use std::f64::consts::PI;

use faer::Mat;
use serde::Serialize;

use crate::dense::{descending_eigenvalues, matmul};
use crate::fetch::fetch_rows;
use crate::mu::loglog_slope;
use crate::tile::{Rect, active_in};
use crate::{CompressError, CompressSettings, Method, TransportSource, compress};

/// One point of a dimensionality curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DimPoint {
    /// Patch side (pixels) or, in flatland, the half-width β (radians).
    pub size: f64,
    /// Patch area `p` in pixels (flatland: pixels in the patch).
    pub area: usize,
    /// Dimensionality `n`: singular values holding the asked energy fraction.
    pub n: usize,
}

/// Dimensionality versus patch size with its fitted log–log slope.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DimCurve {
    /// The points, by increasing size.
    pub points: Vec<DimPoint>,
    /// Least-squares slope of `ln n` against `ln area` over all points.
    pub slope: Option<f64>,
}

/// Number of leading eigenvalues (descending, non-negative) holding `energy` of their sum.
pub fn dimensionality(eigenvalues: &[f64], energy: f64) -> usize {
    let total: f64 = eigenvalues.iter().map(|x| x.max(0.0)).sum();
    if total <= 0.0 {
        return 0;
    }
    let mut acc = 0.0;
    for (k, &x) in eigenvalues.iter().enumerate() {
        acc += x.max(0.0);
        if acc >= energy * total {
            return k + 1;
        }
    }
    eigenvalues.len()
}

/// Dimensionality of the raw transport rows of square patches of the given sides centred on
/// `centre = (x, y)` (clipped to the image, active pixels only), paper Fig. 7 (which uses
/// `energy = 0.9995`).
pub fn dimensionality_vs_area(
    source: &dyn TransportSource,
    centre: (usize, usize),
    sides: &[usize],
    energy: f64,
) -> Result<DimCurve, CompressError> {
    let (w, h, l) = (
        source.width() as u32,
        source.height() as u32,
        source.lights(),
    );
    let mut points = Vec::new();
    for &side in sides {
        let side = side.max(1) as u32;
        let x0 = (centre.0 as u32)
            .saturating_sub(side / 2)
            .min(w.saturating_sub(side));
        let y0 = (centre.1 as u32)
            .saturating_sub(side / 2)
            .min(h.saturating_sub(side));
        let rect = Rect {
            x0,
            y0,
            w: side.min(w),
            h: side.min(h),
        };
        let pixels = active_in(source, rect);
        if pixels.is_empty() {
            continue;
        }
        let rows = fetch_rows(source, &pixels)?;
        let t = Mat::from_fn(pixels.len(), l, |i, j| rows[i * l + j] as f64);
        let g = matmul(t.as_ref(), t.as_ref().transpose());
        let n = dimensionality(
            &descending_eigenvalues(g.as_ref(), "analysis eigenvalues")?,
            energy,
        );
        points.push(DimPoint {
            size: side as f64,
            area: pixels.len(),
            n,
        });
    }
    let slope = loglog_slope(
        &points
            .iter()
            .map(|p| (p.area as f64, p.n as f64))
            .collect::<Vec<_>>(),
    );
    Ok(DimCurve { points, slope })
}

/// One point of a cost curve (paper Fig. 9a, b): both terms of `Σ n_i (N + p_i)` apart.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CostPoint {
    /// Block side B, or cluster count K.
    pub param: usize,
    /// Blocks (clusters) built.
    pub blocks: usize,
    /// `N` of the run.
    #[serde(rename = "N")]
    pub n_global: usize,
    /// `Σ n_i N / P`: global-to-local conversion per pixel (Fig. 9's blue curve).
    pub global_term_per_pixel: f64,
    /// `Σ n_i p_i / P`: local-to-pixel conversion per pixel (Fig. 9's red curve).
    pub pixel_term_per_pixel: f64,
    /// Their sum, the cost per pixel.
    pub cost_per_pixel: f64,
    /// Achieved relative error.
    pub rel_error: f64,
}

fn sweep(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    params: &[usize],
    method: fn(usize) -> Method,
) -> Result<Vec<CostPoint>, CompressError> {
    params
        .iter()
        .map(|&k| {
            let s = CompressSettings {
                method: method(k),
                mu_centres: 0,
                ..settings.clone()
            };
            let (_, r) = compress(source, &s, &|_| {})?;
            let p = r.active_pixels.max(1) as f64;
            Ok(CostPoint {
                param: k,
                blocks: r.blocks,
                n_global: r.n_global,
                global_term_per_pixel: r.cost_global_term as f64 / p,
                pixel_term_per_pixel: r.cost_pixel_term as f64 / p,
                cost_per_pixel: r.cost_per_pixel,
                rel_error: r.rel_error,
            })
        })
        .collect()
}

/// Cost versus fixed block side B (Nayar et al. 2004), paper Fig. 9a. Each point is a full
/// compression with `settings` and `Method::Blocks(B)`.
pub fn cost_vs_block_size(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    sides: &[usize],
) -> Result<Vec<CostPoint>, CompressError> {
    sweep(source, settings, sides, Method::Blocks)
}

/// Cost versus CPCA cluster count K (Sloan et al. 2003), paper Fig. 9b.
pub fn cost_vs_clusters(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    counts: &[usize],
) -> Result<Vec<CostPoint>, CompressError> {
    sweep(source, settings, counts, Method::Cpca)
}

/// The transfer function `f` of the flatland model (paper §2.1, eq. 3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum FlatlandLobe {
    /// Phong lobe `f(x) = max(cos x, 0)^s`.
    Phong {
        /// Exponent `s` (the paper's Fig. 4 uses 50).
        s: f64,
    },
    /// Cast shadow of a step blocker: `f(x) = 1` for `x ∈ [0, π)`, 0 otherwise.
    Step,
}

impl FlatlandLobe {
    fn f(&self, x: f64) -> f64 {
        let x = wrap(x);
        match *self {
            FlatlandLobe::Phong { s } => x.cos().max(0.0).powf(s),
            FlatlandLobe::Step => {
                if x >= 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }

    /// `g(x) = ∫ f(u) f(u + x) du` over the circle (eqs. 5–6): `π − |x|` for the step, a
    /// 8192-point periodic quadrature for Phong (spectrally accurate for this smooth lobe).
    pub fn g(&self, x: f64) -> f64 {
        match *self {
            FlatlandLobe::Step => PI - wrap(x).abs(),
            FlatlandLobe::Phong { .. } => {
                const Q: usize = 8192;
                let du = 2.0 * PI / Q as f64;
                (0..Q)
                    .map(|q| {
                        let u = -PI + (q as f64 + 0.5) * du;
                        self.f(u) * self.f(u + x)
                    })
                    .sum::<f64>()
                    * du
            }
        }
    }
}

/// `x` wrapped into `[−π, π)`.
fn wrap(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// The Toeplitz matrix's spectrum next to the DFT prediction (paper eq. 8, Fig. 4).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FlatlandSpectrum {
    /// Pixels `p` in the patch.
    pub p: usize,
    /// Half-width β of the patch (radians).
    pub beta: f64,
    /// Eigenvalues of `M_ij = g((i − j) Δ)`, `Δ = 2β/p`, descending.
    pub eigenvalues: Vec<f64>,
    /// `λ_r ≈ Σ_{k=−(p−1)}^{p−1} g_k e^{2πikr/p}` for `r = 0 … p−1`, sorted descending.
    pub dft: Vec<f64>,
}

/// Eigenvalues of the discretised covariance `M` of a patch of half-width `beta` sampled at
/// `p` pixels, and the truncated DFT of `g_k` that eq. (8) predicts them by.
pub fn flatland_spectrum(
    lobe: FlatlandLobe,
    p: usize,
    beta: f64,
) -> Result<FlatlandSpectrum, CompressError> {
    let delta = 2.0 * beta / p as f64;
    let g: Vec<f64> = (0..p).map(|k| lobe.g(k as f64 * delta)).collect();
    let m = Mat::from_fn(p, p, |i, j| g[i.abs_diff(j)]);
    let eigenvalues = descending_eigenvalues(m.as_ref(), "analysis eigenvalues")?;
    let mut dft: Vec<f64> = (0..p)
        .map(|r| {
            g[0] + 2.0
                * (1..p)
                    .map(|k| g[k] * (2.0 * PI * (k * r % p) as f64 / p as f64).cos())
                    .sum::<f64>()
        })
        .collect();
    dft.sort_by(|a, b| b.total_cmp(a));
    Ok(FlatlandSpectrum {
        p,
        beta,
        eigenvalues,
        dft,
    })
}

/// Flatland dimensionality versus patch half-width β at a fixed sampling density
/// (`pixels_per_radian`), paper Fig. 5: the number of eigenvalues of `M` holding `energy` of
/// the total (the paper's bandwidth: 0.1 % of the energy left out, `energy = 0.999`). The slope
/// is fitted against β (∝ patch area in flatland).
pub fn flatland_dimensionality(
    lobe: FlatlandLobe,
    betas: &[f64],
    pixels_per_radian: f64,
    energy: f64,
) -> Result<DimCurve, CompressError> {
    let mut points = Vec::new();
    for &beta in betas {
        let p = ((2.0 * beta * pixels_per_radian).round() as usize).max(1);
        let s = flatland_spectrum(lobe, p, beta)?;
        points.push(DimPoint {
            size: beta,
            area: p,
            n: dimensionality(&s.eigenvalues, energy),
        });
    }
    let slope = loglog_slope(
        &points
            .iter()
            .map(|p| (p.size, p.n as f64))
            .collect::<Vec<_>>(),
    );
    Ok(DimCurve { points, slope })
}
