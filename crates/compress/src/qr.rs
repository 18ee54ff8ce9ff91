//! Thin QR of tall blocks: Cholesky QR where it is stable, Householder where it is not.
//!
//! The subspace iteration of the global basis re-orthonormalises `l × b` blocks after every
//! operator product; Cholesky QR does that in level-3 products.

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef, Side};

use crate::dense::{matmul, par};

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
/// deficient blocks, such as the hard cases' rank-one rows, end here), or when the second
/// pass is not close to the identity (its factor's diagonal outside [0.9, 1.1]).
pub(crate) fn chol_qr(a: MatRef<'_, f64>, passes: usize) -> Option<Mat<f64>> {
    if a.ncols() == 0 || a.nrows() < a.ncols() {
        return None;
    }
    chol_qr_r(a.to_owned(), passes, false, None).map(|(q, ..)| q)
}

/// [`chol_qr`] on `a` in place (`a` at least as tall as wide, with a column), with the upper
/// triangular `R` of `A = Q R` (the product of the passes' factors `Lᵀ`) where `with_r`, else
/// an empty matrix. With `enough = Some(t)` the passes stop after the first where
/// [`orthogonality_probe`] puts `Q` within `t` of orthonormal. Also returns the passes made
/// and, where they stopped early, that probe.
#[expect(clippy::type_complexity, reason = "a private helper's four results")]
pub(crate) fn chol_qr_r(
    mut q: Mat<f64>,
    passes: usize,
    with_r: bool,
    enough: Option<f64>,
) -> Option<(Mat<f64>, Mat<f64>, usize, Option<f64>)> {
    debug_assert!(q.ncols() > 0 && q.nrows() >= q.ncols());
    let n = q.ncols();
    let mut r = Mat::<f64>::zeros(0, 0);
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
        if with_r {
            // A = Q_new Lᵀ R_old.
            let mut lt = Mat::<f64>::zeros(n, n);
            for j in 0..n {
                for i in j..n {
                    lt[(j, i)] = l[(i, j)];
                }
            }
            r = if pass == 0 {
                lt
            } else {
                matmul(lt.as_ref(), r.as_ref())
            };
        }
        if let Some(t) = enough.filter(|_| pass + 1 < passes) {
            let probe = orthogonality_probe(q.as_ref());
            if probe <= t {
                return Some((q, r, pass + 1, Some(probe)));
            }
        }
    }
    Some((q, r, passes, None))
}

/// An estimate of `‖QᵀQ − I‖₂` from four fixed ±1 probe vectors `x`: the largest
/// `‖Qᵀ(Q x) − x‖ / ‖x‖`, a lower bound that is near the norm for the diffuse errors a
/// Cholesky QR pass leaves (`4 · 4 m n` flops, against the `2 m n²` of a pass).
pub(crate) fn orthogonality_probe(q: MatRef<'_, f64>) -> f64 {
    let n = q.ncols();
    let x = Mat::<f64>::from_fn(n, 4, |i, j| {
        let h = (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15) >> (13 + 7 * j);
        if h & 1 == 0 { 1.0 } else { -1.0 }
    });
    let z = matmul(q.transpose(), matmul(q, x.as_ref()).as_ref()) - &x;
    (0..4)
        .map(|j| z.col(j).norm_l2() / x.col(j).norm_l2())
        .fold(0.0, f64::max)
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
    use crate::test_matrices::{conditioned, orthogonality};

    /// A Cholesky QR told to stop once one pass is within `t` of orthonormal
    /// ([`orthogonality_probe`], as the Nyström step does): after one pass on a block with
    /// κ = 10² (orthogonal to ~10⁻¹²), both passes on κ = 3·10⁶ (one leaves ~10⁻⁴), `Q R = A` to
    /// rounding either way; the probe is within a factor 10 below the largest entry of
    /// `QᵀQ − I` and never above its 2-norm; and the N columns a used basis takes are made
    /// orthonormal to rounding by one more pass.
    #[test]
    fn a_cholesky_qr_stops_at_the_first_pass_that_is_orthonormal_enough() {
        for (kappa, passes) in [(1e2, 1), (3e6, 2)] {
            let a = conditioned(600, 80, kappa, 4);
            let (q, r, made, probe) = chol_qr_r(
                a.clone(),
                2,
                true,
                Some(crate::basis::ritz::NYSTROM_ORTH_MAX),
            )
            .unwrap();
            assert_eq!(
                (made, probe.is_some()),
                (passes, passes == 1),
                "κ {kappa:e}"
            );
            assert!(
                (matmul(q.as_ref(), r.as_ref()) - &a).norm_max() < 1e-13,
                "κ {kappa:e}"
            );
            let one = chol_qr(a.as_ref(), 1).unwrap();
            let (dev, probe) = (
                orthogonality(one.as_ref()),
                orthogonality_probe(one.as_ref()),
            );
            let g = matmul(one.as_ref().transpose(), one.as_ref()) - Mat::<f64>::identity(80, 80);
            let two_norm = g.singular_values().unwrap()[0];
            assert!(
                probe <= two_norm * (1.0 + 1e-6) && probe >= dev / 10.0,
                "{probe:e} {dev:e}"
            );
            if passes == 1 {
                assert!(dev < 1e-10 && orthogonality(q.as_ref()) < 1e-10);
            } else {
                assert!(dev > crate::basis::ritz::NYSTROM_ORTH_MAX, "{dev:e}");
                assert!(orthogonality(q.as_ref()) < 1e-13);
            }
            let v = chol_qr(one.as_ref().subcols(0, 50), 1).unwrap();
            assert!(orthogonality(v.as_ref()) < 1e-13, "κ {kappa:e}");
        }
    }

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
