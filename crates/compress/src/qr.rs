//! Thin QR of tall blocks: Cholesky QR where it is stable, Householder where it is not.
//!
//! The subspace iteration of the global basis re-orthonormalises `l × b` blocks after every
//! operator product; Cholesky QR does that in level-3 products.

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef, Side};

use crate::dense::par;

/// Orthonormal basis of the column span of `a`: the Q factor of its thin QR with R's diagonal
/// positive (the column signs kept). Two Cholesky QR passes (CholQR2) where they are stable,
/// a Householder QR otherwise.
pub(crate) fn orthonormalise(a: MatRef<'_, f64>) -> Mat<f64> {
    chol_qr(a, 2).unwrap_or_else(|| householder_q(a))
}

/// A basis of the column span of `a` for the next power step, where only the span and a good
/// conditioning matter: one Cholesky QR pass (orthogonal to about `u κ(A)² ≤ 10⁻²`), or
/// Householder where that pass is not stable.
pub(crate) fn condition(a: MatRef<'_, f64>) -> Mat<f64> {
    chol_qr(a, 1).unwrap_or_else(|| householder_q(a))
}

/// Cholesky QR in `passes` passes (CholQR2 for two): `Q₁ = A R₁⁻¹` with `R₁ᵀ R₁ = AᵀA`, then
/// the same on `Q₁`. Each pass is a symmetric Gram product and a triangular solve (`2 m n²`
/// flops for `m × n`), both level-3 kernels, where a Householder QR with its explicit Q takes
/// `4 m n²` with half of them in level-2 panels. In exact arithmetic it is the same Q.
///
/// One pass leaves an orthogonality error of about `u κ(A)²`, the second removes it while
/// `κ(A) ≲ u^(−1/2) ≈ 10⁸` (Yamamoto et al. 2015). `None` (use Householder) when the first
/// Cholesky breaks down or its diagonal spans more than 10⁷ (κ at least that large; rank
/// deficient blocks end here), or when the second pass is not close to the identity (its
/// factor's diagonal outside [0.9, 1.1]).
pub(crate) fn chol_qr(a: MatRef<'_, f64>, passes: usize) -> Option<Mat<f64>> {
    if a.ncols() == 0 || a.nrows() < a.ncols() {
        return None;
    }
    let mut q = a.to_owned();
    let n = q.ncols();
    for pass in 0..passes {
        let mut g = Mat::<f64>::zeros(n, n);
        triangular::matmul(
            g.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Replace,
            q.as_ref().transpose(),
            BlockStructure::Rectangular,
            q.as_ref(),
            BlockStructure::Rectangular,
            1.0,
            par(),
        );
        let llt = g.llt(Side::Lower).ok()?;
        let l = llt.L();
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for k in 0..l.nrows() {
            let d = l[(k, k)];
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let ok = if pass == 0 {
            lo.is_finite() && lo > 1e-7 * hi
        } else {
            lo >= 0.9 && hi <= 1.1
        };
        if !ok {
            return None;
        }
        // Q ← Q L⁻ᵀ, i.e. Qᵀ ← L⁻¹ Qᵀ.
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            l,
            q.as_mut().transpose_mut(),
            par(),
        );
    }
    Some(q)
}

/// The Q factor of a Householder thin QR of `a`, column signs kept (R's diagonal positive).
pub(crate) fn householder_q(a: MatRef<'_, f64>) -> Mat<f64> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::matmul;
    use crate::test_matrices::{conditioned, orthogonality};

    /// Up to κ = 10⁶ two Cholesky passes give Householder's Q (same signs) to rounding; one
    /// pass is a well-conditioned basis of the same span.
    #[test]
    fn cholesky_qr_matches_householder_where_it_is_used() {
        for kappa in [1.0, 1e3, 1e6] {
            let a = conditioned(400, 60, kappa, 3);
            let q2 = chol_qr(a.as_ref(), 2).expect("CholQR2 runs at this conditioning");
            assert!(orthogonality(q2.as_ref()) < 1e-13, "κ {kappa}");
            let h = householder_q(a.as_ref());
            let d = (&q2 - &h).norm_max();
            assert!(
                d < 1e-9 * kappa.max(1.0),
                "κ {kappa}: differs from Householder by {d}"
            );
            let q1 = chol_qr(a.as_ref(), 1).expect("one pass");
            assert!(orthogonality(q1.as_ref()) < 1e-15 * kappa * kappa + 1e-13);
            // Same span: projecting A on it loses nothing.
            let o = orthonormalise(q1.as_ref());
            let r = &a
                - matmul(
                    o.as_ref(),
                    matmul(o.as_ref().transpose(), a.as_ref()).as_ref(),
                );
            assert!(
                r.norm_max() < 1e-12,
                "κ {kappa}: span lost {}",
                r.norm_max()
            );
        }
    }

    /// Past κ ≈ 10⁷, and on rank-deficient blocks, Cholesky QR declines and the Householder
    /// fallback still returns orthonormal columns.
    #[test]
    fn ill_conditioned_and_rank_deficient_blocks_fall_back_to_householder() {
        let rank_one = Mat::from_fn(300, 40, |i, j| (i as f64 + 1.0) * (j as f64 - 7.5));
        let zero = Mat::<f64>::zeros(300, 40);
        for (name, a) in [
            ("κ 1e10", conditioned(300, 40, 1e10, 5)),
            ("rank one", rank_one),
            ("zero", zero),
        ] {
            assert!(chol_qr(a.as_ref(), 2).is_none(), "{name}: Cholesky QR ran");
            assert!(chol_qr(a.as_ref(), 1).is_none(), "{name}: one pass ran");
            let q = orthonormalise(a.as_ref());
            assert!(q.norm_max().is_finite());
            assert!(orthogonality(q.as_ref()) < 1e-12, "{name}");
        }
    }
}
