//! Block factorisation in f64: the singular value decomposition of a projected block
//! `X_i = T_i V_g` (p × N), `X_i = U_i Σ_i V_iᵀ`, with the tails `Σ_{k ≥ n} σ_k²` that the
//! error budget ([`crate::budget`]) truncates on.
//!
//! Two routes, chosen by block shape ([`FactorPath::Auto`]):
//! - **Gram** (wide blocks, `p ≤ N`): eigenvectors `U` of the `p × p` Gram matrix `X Xᵀ`, then
//!   `W = Uᵀ X`. `U` is square and orthonormal to machine precision, so the discarded energy
//!   `‖X‖² − ‖W_{<n}‖²` is the sum of the squared row norms of the dropped rows of `W`; the
//!   singular values are taken as those row norms, not as `√λ`, so they stay accurate even
//!   where the Gram matrix squares the condition number (entries spanning 10¹⁰).
//! - **SVD** (tall blocks, `p > N`): faer's thin SVD. Recovering `U = X V Σ⁻¹` from the smaller
//!   `N × N` Gram matrix would lose orthogonality for small singular values, so it is not used.

use faer::{Accum, Mat, MatRef, Side};

use crate::CompressError;
use crate::dense::{
    col_slice_mut, columns, descending_eigenvalues, divided, fix_parallelism, gram_lower, matmul,
    par_for,
};

/// Which factorisation route a block takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FactorPath {
    /// Gram/eigen when `p ≤ N`, thin SVD otherwise (the default).
    #[default]
    Auto,
    /// Always the eigen decomposition of `X Xᵀ` (any shape; cost `p²N + p³`).
    Gram,
    /// Always faer's thin SVD.
    Svd,
}

/// The full spectrum of one block: `X = U diag(σ) Vᵀ` with `W = Uᵀ X = diag(σ) Vᵀ`.
#[derive(Clone, Debug)]
pub struct Spectrum {
    /// `p × m` orthonormal columns, `m = min(p, N)` (Gram route: `m = p`), in the order of
    /// `sigma`.
    pub u: Mat<f64>,
    /// Singular values, descending.
    pub sigma: Vec<f64>,
    /// `tails[n] = Σ_{k ≥ n} σ_k²`: the squared Frobenius error of keeping `n` vectors
    /// (`tails.len() = sigma.len() + 1`, last entry 0).
    pub tails: Vec<f64>,
}

impl Spectrum {
    /// Smallest `n` whose squared truncation error `tails[n]` is at most `budget` (eq. 2 with
    /// the docs/design.md §5.4 budget); 0 for an all-zero block.
    pub fn smallest_n(&self, budget: f64) -> usize {
        smallest_n(&self.tails, budget)
    }

    /// `‖X‖²_F`.
    pub fn energy(&self) -> f64 {
        self.tails[0]
    }

    /// `W_n = U_nᵀ X` (n × N): the coefficients of the first `n` vectors, the optimal ones for
    /// the given `U_n` whatever the rounding of the decomposition.
    pub fn coefficients(&self, x: MatRef<'_, f64>, n: usize) -> Mat<f64> {
        let un = self.u.as_ref().subcols(0, n);
        let mut w = Mat::<f64>::zeros(n, x.ncols());
        if n > 0 {
            let par = par_for(n, un.nrows(), x.ncols());
            faer::linalg::matmul::matmul(w.as_mut(), Accum::Replace, un.transpose(), x, 1.0, par);
        }
        w
    }
}

/// Smallest `n` with `tails[n] ≤ budget`; `tails` is non-increasing and ends with 0.
pub fn smallest_n(tails: &[f64], budget: f64) -> usize {
    tails
        .iter()
        .position(|&t| t <= budget)
        .unwrap_or(tails.len().saturating_sub(1))
}

/// Suffix sums of squares: `tails[n] = Σ_{k ≥ n} σ_k²`, accumulated from the small end.
pub fn tails_of(sigma: &[f64]) -> Vec<f64> {
    let energies: Vec<f64> = sigma.iter().map(|s| s * s).collect();
    energy_tails(&energies, 0.0)
}

/// The spectrum of `x` (p × N) by the route `path` picks for its shape.
pub fn factor(x: MatRef<'_, f64>, path: FactorPath) -> Result<Spectrum, CompressError> {
    fix_parallelism();
    let (p, n) = (x.nrows(), x.ncols());
    if p == 0 || n == 0 {
        return Ok(Spectrum {
            u: Mat::zeros(p, 0),
            sigma: Vec::new(),
            tails: vec![0.0],
        });
    }
    let gram = match path {
        FactorPath::Auto => p <= n,
        FactorPath::Gram => true,
        FactorPath::Svd => false,
    };
    if x.norm_max() == 0.0 {
        // Exact zero block: any orthonormal basis, all singular values 0.
        let m = if gram { p } else { p.min(n) };
        let u = Mat::from_fn(p, m, |i, j| if i == j { 1.0 } else { 0.0 });
        return Ok(Spectrum {
            u,
            sigma: vec![0.0; m],
            tails: vec![0.0; m + 1],
        });
    }
    if gram { factor_gram(x) } else { factor_svd(x) }
}

fn factor_gram(x: MatRef<'_, f64>) -> Result<Spectrum, CompressError> {
    let p = x.nrows();
    // Scale to unit max entry so the Gram matrix neither overflows nor underflows.
    let scale = x.norm_max();
    let xs = divided(x, scale);
    let g = gram_lower(xs.as_ref(), false);
    let evd = gram_eigen(&g)?;
    let vecs = evd.U();
    // W = Uᵀ X; its row norms are the singular values (accurate even for tiny ones). Summed
    // column by column (contiguous), on the scaled rows, whose entries are at most √(pN): no
    // overflow.
    let w = matmul(vecs.transpose(), xs.as_ref());
    let mut sq = vec![0.0f64; p];
    for j in 0..w.ncols() {
        for (acc, &v) in sq.iter_mut().zip(w.col(j).iter()) {
            *acc += v * v;
        }
    }
    let norms: Vec<f64> = sq.iter().map(|&s2| s2.sqrt() * scale).collect();
    Ok(by_norms(vecs, &norms))
}

/// The eigen decomposition of a block's Gram matrix `X Xᵀ`.
fn gram_eigen(g: &Mat<f64>) -> Result<faer::linalg::solvers::SelfAdjointEigen<f64>, CompressError> {
    g.self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "Gram eigen decomposition",
        })
}

/// The Gram route's spectrum from the eigenvectors `vecs` and the norms of the rows of
/// `W = vecsᵀ X`, which are the singular values, by descending norm.
fn by_norms(vecs: MatRef<'_, f64>, norms: &[f64]) -> Spectrum {
    let order = descending(norms);
    let u = columns(vecs, &order);
    let sigma: Vec<f64> = order.iter().map(|&k| norms[k]).collect();
    let tails = tails_of(&sigma);
    Spectrum { u, sigma, tails }
}

/// The indices of `norms` from the largest to the smallest (the order of the singular values
/// the Gram route reads off the norms of `W`).
fn descending(norms: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..norms.len()).collect();
    order.sort_by(|&a, &b| norms[b].total_cmp(&norms[a]));
    order
}

/// Singular values below this fraction of the largest are where [`factor_leading`]'s column
/// Gram route stops trusting its vectors: `U = X V / σ` is orthonormal to about
/// `2⁻⁵³ (σ₀ / σ_k)²`, 10⁻⁸ here.
const LEADING_SIGMA_MIN: f64 = 1e-4;

/// The leading part of the spectrum of a tall `x` (p > N) that a caller needs for squared
/// truncation errors down to `floor`, through the eigen decomposition of the `N × N` column
/// Gram `XᵀX` (`2pN² + 9N³` flops, a third of the thin SVD's on the quadtree's tall roots). The singular values are the norms of `X v_k` and the tails are exact (`V` is
/// orthonormal); the vectors `X v_k / σ_k` are kept down to [`LEADING_SIGMA_MIN`] `σ₀` only,
/// so `u` may have fewer columns than the full spectrum and `tails[u.ncols()]` is then not 0
/// but at most `floor`. Where those vectors cannot reach `floor`, or `x` is not tall, this is
/// [`factor`] with [`FactorPath::Auto`] (the full spectrum).
pub(crate) fn factor_leading(x: MatRef<'_, f64>, floor: f64) -> Result<Spectrum, CompressError> {
    fix_parallelism();
    let (p, n) = (x.nrows(), x.ncols());
    if p <= n || n == 0 || floor.is_nan() || floor <= 0.0 || x.norm_max() == 0.0 {
        return factor(x, FactorPath::Auto);
    }
    let scale = x.norm_max();
    let xs = divided(x, scale);
    let g = gram_lower(xs.as_ref(), true);
    let evd = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "column Gram eigen decomposition",
        })?;
    let w = matmul(xs.as_ref(), evd.U());
    let norms: Vec<f64> = (0..n).map(|k| w.col(k).norm_l2()).collect();
    let order = descending(&norms);
    let sigma: Vec<f64> = order.iter().map(|&k| norms[k] * scale).collect();
    let tails = tails_of(&sigma);
    let kept = sigma
        .iter()
        .take_while(|&&s| s > 0.0 && s >= LEADING_SIGMA_MIN * sigma[0])
        .count();
    if tails[kept] > floor {
        return factor(x, FactorPath::Auto);
    }
    let mut u = columns(w.as_ref(), &order[..kept]);
    for (j, col) in u.col_iter_mut().enumerate() {
        let norm = norms[order[j]];
        for v in col_slice_mut(col) {
            *v /= norm;
        }
    }
    Ok(Spectrum {
        u,
        sigma: sigma[..kept].to_vec(),
        tails: tails[..=kept].to_vec(),
    })
}

/// `tails[n] = extra + Σ_{k ≥ n} lambda_k` for descending energies `lambda` (from
/// [`energies`]): the tails of a spectrum known by its values, plus a residual `extra` that
/// no vector holds.
pub(crate) fn energy_tails(lambda: &[f64], extra: f64) -> Vec<f64> {
    let mut tails = vec![extra; lambda.len() + 1];
    for k in (0..lambda.len()).rev() {
        tails[k] = tails[k + 1] + lambda[k];
    }
    tails
}

/// The tails `Σ_{k ≥ n} σ_k²` of `x`'s spectrum from its values alone ([`energies`]), for a
/// block whose dimension is all that is needed.
pub(crate) fn value_tails(x: MatRef<'_, f64>) -> Result<Vec<f64>, CompressError> {
    Ok(energy_tails(&energies(x)?, 0.0))
}

/// The squared singular values of `x`, descending, without any vectors: the eigenvalues of
/// the smaller of its two Gram matrices (`min(p, N)² max(p, N) + (4/3) min(p, N)³` flops),
/// computed on `x` scaled
/// to a unit largest entry. Each is accurate to about `10⁻¹⁵ ‖X‖²_F` absolutely (rounding
/// can make an exact zero a tiny negative, clamped to 0): enough to compare tails against
/// per-block budgets, not to resolve singular values below `10⁻⁸ σ₀`.
pub(crate) fn energies(x: MatRef<'_, f64>) -> Result<Vec<f64>, CompressError> {
    fix_parallelism();
    let (p, n) = (x.nrows(), x.ncols());
    let scale = x.norm_max();
    if p == 0 || n == 0 || scale == 0.0 {
        return Ok(vec![0.0; p.min(n)]);
    }
    let xs = divided(x, scale);
    let g = gram_lower(xs.as_ref(), p > n);
    Ok(descending_eigenvalues(g.as_ref(), "Gram eigenvalues")?
        .into_iter()
        .map(|l| l.max(0.0) * scale * scale)
        .collect())
}

fn factor_svd(x: MatRef<'_, f64>) -> Result<Spectrum, CompressError> {
    let scale = x.norm_max();
    let xs = divided(x, scale);
    let (u, s) = match xs.thin_svd() {
        Ok(svd) => (svd.U().to_owned(), svd.S().column_vector().to_owned()),
        // faer's thin SVD can fail to converge on tall, numerically low-rank blocks (a real
        // 224 × 147 block of rank 3 does; `tests/hard_svd.rs` keeps it). Then factor
        // `X = Q R` first and take the SVD of the small square `R`: `X = (Q U_R) Σ V_Rᵀ`, the
        // same singular values, and `Q U_R` orthonormal. Both steps are backward stable.
        Err(_) => svd_via_qr(xs.as_ref())?,
    };
    let sigma: Vec<f64> = (0..s.nrows()).map(|k| s[k].max(0.0) * scale).collect();
    let tails = tails_of(&sigma);
    Ok(Spectrum { u, sigma, tails })
}

/// The thin SVD of `x` (p × N, p > N) through a Householder QR and the SVD of its `R`; the
/// column-pivoted QR when the plain one's `R` does not converge either.
fn svd_via_qr(x: MatRef<'_, f64>) -> Result<(Mat<f64>, faer::Col<f64>), CompressError> {
    let fail = CompressError::Factorization {
        what: "thin SVD (also through QR)",
    };
    let qr = x.qr();
    if let Ok(svd) = qr.thin_R().thin_svd() {
        let u = matmul(qr.compute_thin_Q().as_ref(), svd.U());
        return Ok((u, svd.S().column_vector().to_owned()));
    }
    // X P = Q R: the left singular vectors of X are those of R, moved by Q.
    let cp = x.col_piv_qr();
    let svd = cp.thin_R().thin_svd().map_err(|_| fail)?;
    let u = matmul(cp.compute_thin_Q().as_ref(), svd.U());
    Ok((u, svd.S().column_vector().to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tall `p × n` block with singular values `decay^k`.
    fn decaying(p: usize, n: usize, decay: f64) -> Mat<f64> {
        let mut s = 1u64;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let a = Mat::from_fn(p, n, |_, _| rnd());
        let b = Mat::from_fn(n, n, |_, _| rnd());
        let qa = a.qr().compute_thin_Q();
        let qb = b.qr().compute_thin_Q();
        let d = Mat::from_fn(n, n, |i, j| if i == j { decay.powi(i as i32) } else { 0.0 });
        matmul(
            matmul(qa.as_ref(), d.as_ref()).as_ref(),
            qb.as_ref().transpose(),
        )
    }

    /// The values-only spectrum (tile roots' split decisions, the μ patches) against the thin
    /// SVD: every squared singular value to 1e-12 of the block's energy, tall and wide, at
    /// entries spanning 10¹⁰ and rank one (the zero energies clamped to 0, never negative),
    /// and an all-zero block; their tails then give the SVD's n at every budget.
    #[test]
    fn energies_match_the_svd() -> anyhow::Result<()> {
        let tall = decaying(300, 80, 0.8);
        let wide = tall.transpose().to_owned();
        let spanning = Mat::from_fn(120, 60, |i, j| {
            tall[(i, j)] * 10f64.powi((i % 11) as i32 - 5)
        });
        let rank_one = Mat::from_fn(90, 40, |i, j| (1.0 + i as f64) * (2.0 + (j % 7) as f64));
        for (name, x) in [
            ("tall", &tall),
            ("wide", &wide),
            ("spanning", &spanning),
            ("rank one", &rank_one),
        ] {
            let svd = factor(x.as_ref(), FactorPath::Svd)?;
            let e = energies(x.as_ref())?;
            let energy = svd.energy();
            assert_eq!(e.len(), svd.sigma.len(), "{name}");
            for (k, (&l, &s)) in e.iter().zip(&svd.sigma).enumerate() {
                assert!(l >= 0.0, "{name}: λ{k} = {l}");
                assert!(
                    (l - s * s).abs() <= 1e-12 * energy,
                    "{name}: λ{k} = {l} against {}",
                    s * s
                );
            }
            let tails = value_tails(x.as_ref())?;
            for frac in [0.5, 1e-2, 1e-4, 1e-6] {
                let floor = frac * energy;
                assert_eq!(
                    smallest_n(&tails, floor),
                    svd.smallest_n(floor),
                    "{name} at {frac}"
                );
            }
        }
        assert_eq!(energies(Mat::<f64>::zeros(5, 3).as_ref())?, vec![0.0; 3]);
        Ok(())
    }

    /// The column-Gram route gives the thin SVD's singular values and exact tails, vectors
    /// orthonormal to 1e-8 down to where it stops, a last tail within the floor, and the full
    /// spectrum (the SVD's) when the floor asks for vectors it does not trust.
    #[test]
    fn leading_spectrum_matches_the_svd_and_stops_within_its_floor() -> anyhow::Result<()> {
        let (p, n) = (300, 80);
        let x = decaying(p, n, 0.8);
        let svd = factor(x.as_ref(), FactorPath::Svd)?;
        let energy = svd.energy();
        let floor = 1e-6 * energy;
        let lead = factor_leading(x.as_ref(), floor)?;
        let k = lead.u.ncols();
        assert!(k < n, "stops early: {k} of {n}");
        assert_eq!(lead.sigma.len(), k);
        assert!(lead.tails[k] <= floor && lead.tails[k] > 0.0);
        for i in 0..k {
            assert!((lead.sigma[i] - svd.sigma[i]).abs() <= 1e-10 * svd.sigma[0]);
            assert!((lead.tails[i] - svd.tails[i]).abs() <= 1e-12 * energy);
        }
        let g = matmul(lead.u.as_ref().transpose(), lead.u.as_ref());
        for i in 0..k {
            for j in 0..k {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!(
                    (g[(i, j)] - want).abs() <= 1e-8,
                    "UᵀU[{i},{j}] = {}",
                    g[(i, j)]
                );
            }
        }
        // A floor below what the trusted vectors reach (0.8^k < 1e-4 from k = 42 on): the full
        // spectrum, as the SVD gives it.
        let full = factor_leading(x.as_ref(), 1e-12 * energy)?;
        assert_eq!(full.sigma.len(), n);
        assert_eq!(*full.tails.last().unwrap(), 0.0);
        // Not tall, or no floor: the plain route.
        let wide = factor_leading(x.as_ref().subrows(0, 60), floor)?;
        assert_eq!(wide.sigma.len(), 60);
        let none = factor_leading(x.as_ref(), 0.0)?;
        assert_eq!(none.sigma.len(), n);
        Ok(())
    }
}
