//! The global light basis `V_g` (DESIGN §5.1, paper §4.1 and §5.1): the leading right singular
//! vectors of a stratified random sample of transport rows.

use faer::{Mat, MatRef, Side};
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;

use crate::linalg::matmul;
use crate::rows::fetch_rows;

use crate::{CompressError, TransportSource};

/// The global basis and what the sample says about the error budget.
pub(crate) struct GlobalBasis {
    /// `l × N`, f32-representable values (the ones the model stores), orthonormal columns.
    pub v: Mat<f64>,
    /// `VᵀV` of the rounded basis (`N × N`), for the exact global loss.
    pub gram: Mat<f64>,
    /// Sampled pixels.
    pub sample: Vec<u32>,
    /// `(P / s) Σ_sample ‖t‖²`: the estimate of `‖T‖²_F`.
    pub norm2_est: f64,
    /// The global loss estimate: on the held-out rows, or in-sample (optimistic).
    pub loss2_est: f64,
    /// `[sample rows, N]` for nested stratified sub-samples (¼, ½, all): N's stability.
    pub n_by_sample: Vec<[usize; 2]>,
    /// Whether N was chosen on held-out rows.
    pub held_out: bool,
}

impl GlobalBasis {
    pub(crate) fn n(&self) -> usize {
        self.v.ncols()
    }

    /// Row-major f32 copy for the model (`basis[j·N + k]`).
    pub(crate) fn to_f32(&self) -> Vec<f32> {
        crate::linalg::to_f32_rows(self.v.as_ref(), self.n())
    }
}

/// One pixel drawn uniformly from each of `s` equal strata of `active` (raster order, so the
/// strata are bands of the image); all of `active` when `s ≥ P`.
pub(crate) fn stratified_sample(active: &[u32], s: usize, seed: u64) -> Vec<u32> {
    let p = active.len();
    if s >= p {
        return active.to_vec();
    }
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..s)
        .map(|k| {
            let lo = k * p / s;
            let hi = ((k + 1) * p / s).max(lo + 1);
            active[rng.random_range(lo..hi)]
        })
        .collect()
}

/// Number of leading terms of `lambda` (descending energies) holding the fraction `energy`.
fn count_for_energy(lambda: &[f64], energy: f64) -> usize {
    let total: f64 = lambda.iter().sum();
    if total <= 0.0 {
        return 1;
    }
    if energy >= 1.0 {
        // Numerical rank of the sample.
        let tol = lambda[0] * 1e-26;
        return lambda.iter().filter(|&&x| x > tol).count().max(1);
    }
    let target = energy * total;
    let mut acc = 0.0;
    for (k, &x) in lambda.iter().enumerate() {
        acc += x;
        if acc >= target {
            return k + 1;
        }
    }
    lambda.len().max(1)
}

/// Descending eigenvalues of the Gram matrix of the smaller side of `s` (σ² of `s`).
fn sample_energies(s: MatRef<'_, f64>) -> Result<Vec<f64>, CompressError> {
    let g = if s.nrows() <= s.ncols() {
        matmul(s, s.transpose())
    } else {
        matmul(s.transpose(), s)
    };
    let mut ev =
        g.self_adjoint_eigenvalues(Side::Lower)
            .map_err(|_| CompressError::Factorization {
                what: "sample Gram eigenvalues",
            })?;
    ev.reverse();
    Ok(ev.into_iter().map(|x| x.max(0.0)).collect())
}

/// One sampled row in `HOLD` is held out of the fit to estimate the global loss.
pub(crate) const HOLD: usize = 5;

/// Fits the global basis to a stratified sample of `sample_rows` active pixels.
///
/// `N` keeps the fraction `energy` of the fitted rows' energy (paper §5.1). With `held_out`,
/// every [`HOLD`]-th sampled row is left out of the fit and the global loss is estimated on
/// those rows: unbiased, where the in-sample loss underestimates it.
pub(crate) fn global_basis(
    source: &dyn TransportSource,
    active: &[u32],
    sample_rows: usize,
    energy: f64,
    held_out: bool,
    seed: u64,
) -> Result<GlobalBasis, CompressError> {
    let l = source.lights();
    let sample = stratified_sample(active, sample_rows, seed);
    let s = sample.len();
    let rows = fetch_rows(source, &sample)?;
    let scale = rows.iter().fold(0.0f32, |m, &x| m.max(x.abs())) as f64;
    let inv = if scale > 0.0 { 1.0 / scale } else { 1.0 };
    // Scaled sample, s × l.
    let sm = Mat::from_fn(s, l, |i, j| rows[i * l + j] as f64 * inv);
    let ratio = active.len() as f64 / s as f64;
    let norm2_all = sm.squared_norm_l2();

    let cv = held_out && s >= 64 && s < active.len() && scale > 0.0;
    let (fit_rows, v, loss_rows): (Mat<f64>, Mat<f64>, Option<Mat<f64>>) = if cv {
        let fit_idx: Vec<usize> = (0..s).filter(|i| i % HOLD != HOLD - 1).collect();
        let hold_idx: Vec<usize> = (0..s).filter(|i| i % HOLD == HOLD - 1).collect();
        let fit = Mat::from_fn(fit_idx.len(), l, |i, j| sm[(fit_idx[i], j)]);
        let hold = Mat::from_fn(hold_idx.len(), l, |i, j| sm[(hold_idx[i], j)]);
        let v = fit_basis(fit.as_ref(), energy)?;
        (fit, v, Some(hold))
    } else {
        let v = fit_basis(sm.as_ref(), energy)?;
        (sm.to_owned(), v, None)
    };

    // Round to the f32 values the model stores; all error accounting uses these.
    let v = Mat::from_fn(v.nrows(), v.ncols(), |i, j| v[(i, j)] as f32 as f64);
    let gram = matmul(v.as_ref().transpose(), v.as_ref());

    // Budget estimates (unscaled units): the loss on the held-out rows when there are some,
    // else on the sample itself (optimistic).
    let lr = loss_rows.as_ref().unwrap_or(&sm);
    let x = matmul(lr.as_ref(), v.as_ref());
    let loss2 = crate::rows::global_loss2(lr.squared_norm_l2(), x.as_ref(), gram.as_ref());
    let norm2_est = norm2_all * scale * scale * ratio;
    let loss2_est = loss2 * scale * scale * active.len() as f64 / lr.nrows() as f64;

    // In-sample N on nested stratified sub-samples of the fitted rows (every 4th, every 2nd,
    // all): how N grows with the sample.
    let mut n_by_sample = Vec::new();
    let f = fit_rows.nrows();
    if scale > 0.0 {
        for step in [4usize, 2, 1] {
            if f / step < 16 {
                continue;
            }
            let idx: Vec<usize> = (0..f).step_by(step).collect();
            let sub = Mat::from_fn(idx.len(), l, |i, j| fit_rows[(idx[i], j)]);
            let lambda = sample_energies(sub.as_ref())?;
            n_by_sample.push([idx.len(), count_for_energy(&lambda, energy)]);
        }
    }

    Ok(GlobalBasis {
        v,
        gram,
        sample,
        norm2_est,
        loss2_est,
        n_by_sample,
        held_out: cv,
    })
}

/// Leading right singular vectors of `sm` (rows × l) holding the fraction `energy` of its
/// energy, orthonormal.
fn fit_basis(sm: MatRef<'_, f64>, energy: f64) -> Result<Mat<f64>, CompressError> {
    let (s, l) = (sm.nrows(), sm.ncols());
    if sm.norm_max() == 0.0 {
        return Ok(Mat::from_fn(l, 1, |i, _| if i == 0 { 1.0 } else { 0.0 }));
    }
    if energy >= 1.0 - 1e-8 {
        // Near-lossless: the thin SVD of Sᵀ resolves small singular values that the Gram
        // matrix would square away.
        let svd = sm
            .transpose()
            .thin_svd()
            .map_err(|_| CompressError::Factorization { what: "sample SVD" })?;
        let sv = svd.S().column_vector();
        let lambda: Vec<f64> = (0..sv.nrows()).map(|k| sv[k] * sv[k]).collect();
        let n = count_for_energy(&lambda, energy);
        return Ok(svd.U().subcols(0, n).to_owned());
    }
    if s <= l {
        // Gram of the sample rows (s × s), V = Sᵀ U Σ⁻¹, re-orthonormalised by QR.
        let g = matmul(sm, sm.transpose());
        let evd = g
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| CompressError::Factorization {
                what: "sample Gram eigen decomposition",
            })?;
        let sdiag = evd.S().column_vector();
        let lambda: Vec<f64> = (0..s).rev().map(|k| sdiag[k].max(0.0)).collect();
        let n = count_for_energy(&lambda, energy);
        let uvec = Mat::from_fn(s, n, |i, j| evd.U()[(i, s - 1 - j)]);
        let mut vt = matmul(sm.transpose(), uvec.as_ref());
        for j in 0..n {
            let inv_sigma = 1.0 / lambda[j].sqrt().max(f64::MIN_POSITIVE);
            for i in 0..l {
                vt[(i, j)] *= inv_sigma;
            }
        }
        return Ok(orthonormalise(vt.as_ref()));
    }
    // More sample rows than lights: eigenvectors of the l × l Gram SᵀS.
    let g = matmul(sm.transpose(), sm);
    let evd = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "light Gram eigen decomposition",
        })?;
    let sdiag = evd.S().column_vector();
    let lambda: Vec<f64> = (0..l).rev().map(|k| sdiag[k].max(0.0)).collect();
    let n = count_for_energy(&lambda, energy);
    Ok(Mat::from_fn(l, n, |i, j| evd.U()[(i, l - 1 - j)]))
}

/// Orthonormal basis of the column span of `a` (thin QR, Q factor), column signs kept.
fn orthonormalise(a: MatRef<'_, f64>) -> Mat<f64> {
    let qr = a.qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let mut q = q;
    for j in 0..q.ncols() {
        if r[(j, j)] < 0.0 {
            for i in 0..q.nrows() {
                q[(i, j)] = -q[(i, j)];
            }
        }
    }
    q
}

/// `Σ_rows x G xᵀ`: the squared norm of the rows of `x` reconstructed through a
/// not-quite-orthonormal basis with Gram matrix `G`.
pub(crate) fn quad_form_rows(x: MatRef<'_, f64>, g: MatRef<'_, f64>) -> f64 {
    let xg = matmul(x, g);
    let mut acc = 0.0;
    for j in 0..x.ncols() {
        for i in 0..x.nrows() {
            acc += xg[(i, j)] * x[(i, j)];
        }
    }
    acc
}
