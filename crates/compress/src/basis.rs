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
    /// `(P / s) Σ_sample ‖t − V Vᵀ t‖²`: the (in-sample, hence optimistic) global loss estimate.
    pub loss2_est: f64,
    /// `[sample rows, N]` for nested stratified sub-samples (¼, ½, all): N's stability.
    pub n_by_sample: Vec<[usize; 2]>,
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

/// Fits the global basis to a stratified sample of `settings.sample_rows` active pixels.
pub(crate) fn global_basis(
    source: &dyn TransportSource,
    active: &[u32],
    sample_rows: usize,
    energy: f64,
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

    let v = if scale == 0.0 {
        Mat::from_fn(l, 1, |i, _| if i == 0 { 1.0 } else { 0.0 })
    } else if energy >= 1.0 - 1e-8 {
        // Near-lossless: the thin SVD of Sᵀ resolves small singular values that the Gram
        // matrix would square away.
        let svd = sm
            .transpose()
            .thin_svd()
            .map_err(|_| CompressError::Factorization { what: "sample SVD" })?;
        let sv = svd.S().column_vector();
        let lambda: Vec<f64> = (0..sv.nrows()).map(|k| sv[k] * sv[k]).collect();
        let n = count_for_energy(&lambda, energy);
        svd.U().subcols(0, n).to_owned()
    } else if s <= l {
        // Gram of the sample rows (s × s), V = Sᵀ U Σ⁻¹, re-orthonormalised by QR.
        let g = matmul(sm.as_ref(), sm.as_ref().transpose());
        let evd = g
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| CompressError::Factorization {
                what: "sample Gram eigen decomposition",
            })?;
        let sdiag = evd.S().column_vector();
        let lambda: Vec<f64> = (0..s).rev().map(|k| sdiag[k].max(0.0)).collect();
        let n = count_for_energy(&lambda, energy);
        let uvec = Mat::from_fn(s, n, |i, j| evd.U()[(i, s - 1 - j)]);
        let mut vt = matmul(sm.as_ref().transpose(), uvec.as_ref());
        for j in 0..n {
            let inv_sigma = 1.0 / lambda[j].sqrt().max(f64::MIN_POSITIVE);
            for i in 0..l {
                vt[(i, j)] *= inv_sigma;
            }
        }
        orthonormalise(vt.as_ref())
    } else {
        // More sample rows than lights: eigenvectors of the l × l Gram SᵀS.
        let g = matmul(sm.as_ref().transpose(), sm.as_ref());
        let evd = g
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| CompressError::Factorization {
                what: "light Gram eigen decomposition",
            })?;
        let sdiag = evd.S().column_vector();
        let lambda: Vec<f64> = (0..l).rev().map(|k| sdiag[k].max(0.0)).collect();
        let n = count_for_energy(&lambda, energy);
        Mat::from_fn(l, n, |i, j| evd.U()[(i, l - 1 - j)])
    };

    // Round to the f32 values the model stores; all error accounting uses these.
    let v = Mat::from_fn(v.nrows(), v.ncols(), |i, j| v[(i, j)] as f32 as f64);
    let gram = matmul(v.as_ref().transpose(), v.as_ref());

    // Budget estimates from the sample (unscaled units).
    let x = matmul(sm.as_ref(), v.as_ref());
    let norm2 = sm.squared_norm_l2() * scale * scale;
    let x2 = x.squared_norm_l2() * scale * scale;
    let xg2 = quad_form_rows(x.as_ref(), gram.as_ref()) * scale * scale;
    let ratio = active.len() as f64 / s as f64;
    let norm2_est = norm2 * ratio;
    let loss2_est = (norm2 - 2.0 * x2 + xg2).max(0.0) * ratio;

    // N on nested stratified sub-samples (every 4th and every 2nd stratum).
    let mut n_by_sample = Vec::new();
    if scale > 0.0 && s >= 64 {
        for step in [4usize, 2] {
            let idx: Vec<usize> = (0..s).step_by(step).collect();
            let sub = Mat::from_fn(idx.len(), l, |i, j| sm[(idx[i], j)]);
            let lambda = sample_energies(sub.as_ref())?;
            n_by_sample.push([idx.len(), count_for_energy(&lambda, energy)]);
        }
    }
    n_by_sample.push([s, v.ncols()]);

    Ok(GlobalBasis {
        v,
        gram,
        sample,
        norm2_est,
        loss2_est,
        n_by_sample,
    })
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
