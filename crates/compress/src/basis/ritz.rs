//! The randomized block subspace iteration for the leading eigenpairs of the light Gram, and
//! the choice of N from its Ritz values.
//!
//! Only the leading `N ≪ l` eigenvectors are needed, so there is no dense `l × l` eigen
//! decomposition: `b ≈ 1.25 N` columns, a few power steps re-orthonormalised by Cholesky QR,
//! then a Rayleigh–Ritz step, warm-started from the previous sample's basis.

use faer::{Mat, MatRef, Side};
use rand::Rng;
use rand_pcg::Pcg64;

use crate::CompressError;
use crate::dense::{col_slice_mut, map_columns, matmul};
use crate::qr::{condition, orthonormalise};

/// Randomized block subspace iteration for the leading eigenpairs of a symmetric positive
/// semi-definite `l × l` operator `apply`: `b` columns (the columns of `warm` first, then
/// uniform random ones), `iters` power steps with re-orthonormalisation, then a Rayleigh–Ritz
/// step. Returns the orthonormal block `Q` (`l × b`), the orthogonal `U` (`b × b`) whose
/// product `Q U` holds the `b` Ritz vectors, and their Ritz values, descending; where the
/// Rayleigh–Ritz product is exact, the sum of the first `k` Ritz values is the energy the first
/// `k` vectors capture exactly (and at most the true top-`k` eigenvalue sum).
pub(crate) fn ritz(
    apply: impl Fn(MatRef<'_, f64>) -> Mat<f64>,
    l: usize,
    b: usize,
    warm: Option<MatRef<'_, f64>>,
    iters: usize,
    rng: &mut Pcg64,
) -> Result<RitzBlock, CompressError> {
    let b = b.clamp(1, l);
    let w = warm.map_or(0, |w| w.ncols().min(b));
    // Only the basis the Rayleigh–Ritz step projects on must be orthonormal to rounding; the
    // ones before it need the span and a good conditioning. The starting block has that
    // already once its random columns have unit length: the warm ones are orthonormal, and
    // random directions in `l ≥ b` dimensions are nearly orthogonal to them and to each other
    // (`κ ≤ (1 + √(b/l)) / (1 − √(b/l))`), so it goes to the first product without a QR pass.
    //
    // The warm columns, then random ones drawn column by column along column slices (the same
    // draws in the same order as element by element).
    let mut q = Mat::<f64>::zeros(l, b);
    if let Some(wm) = warm {
        q.as_mut().subcols_mut(0, w).copy_from(wm.subcols(0, w));
    }
    for j in w..b {
        let col = col_slice_mut(q.as_mut().col_mut(j));
        for x in col.iter_mut() {
            *x = rng.random_range(-1.0..1.0);
        }
        if iters > 0 {
            let norm = faer::ColRef::from_slice(col).norm_l2();
            if norm > 0.0 {
                for x in col.iter_mut() {
                    *x /= norm;
                }
            }
        }
    }
    let mut q = if iters == 0 {
        orthonormalise(q.as_ref())
    } else {
        q
    };
    for k in 0..iters {
        let y = apply(q.as_ref());
        q = if k + 1 == iters {
            orthonormalise(y.as_ref())
        } else {
            condition(y.as_ref())
        };
    }
    let z = apply(q.as_ref());
    let small = matmul(q.as_ref().transpose(), z.as_ref());
    // The Ritz values and vectors of `Q` from the symmetrised `b × b` projection.
    let small = Mat::from_fn(b, b, |i, j| 0.5 * (small[(i, j)] + small[(j, i)]));
    let evd = small
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "Rayleigh–Ritz eigen decomposition",
        })?;
    let sdiag = evd.S().column_vector();
    let lambda: Vec<f64> = (0..b).rev().map(|k| sdiag[k].max(0.0)).collect();
    let u = Mat::from_fn(b, b, |i, j| evd.U()[(i, b - 1 - j)]);
    Ok(RitzBlock { q, u, lambda })
}

/// What [`ritz`] returns: the Ritz vectors are `Q U`.
pub(crate) struct RitzBlock {
    /// Orthonormal, `l × b`.
    pub q: Mat<f64>,
    /// Orthogonal, `b × b`, columns by descending Ritz value.
    pub u: Mat<f64>,
    /// The Ritz values, descending.
    pub lambda: Vec<f64>,
}

/// The last subspace iteration's Ritz basis, kept unrotated: the Ritz vectors are `Q U`, and
/// forming them costs `2 a b²` flops, but a fit whose sample then grows for N's stability only
/// warm-starts the next one, which needs the span alone, and that is `Q`'s. The basis that is
/// used forms its `N` vectors only.
pub(crate) struct Warm {
    /// Orthonormal `a × b`, on `support`.
    pub q: Mat<f64>,
    /// `b × b` orthogonal, columns by descending Ritz value.
    pub u: Mat<f64>,
    /// The lit lights of the fit, ascending.
    pub support: Vec<usize>,
    /// The N chosen with it.
    pub n: usize,
}

impl Warm {
    /// The first `k` Ritz vectors, on the fit's support.
    pub(crate) fn vectors(&self, k: usize) -> Mat<f64> {
        matmul(self.q.as_ref(), self.u.as_ref().subcols(0, k))
    }

    /// The start block of a fit of `b` columns on the lights `to` (which contain the fit's:
    /// lights only become lit as the sample grows): `Q` where all of it fits, any basis of
    /// its span serving, else the first `b` Ritz vectors.
    pub(crate) fn start(&self, b: usize, to: &[usize], l: usize) -> Mat<f64> {
        let m = if b >= self.q.ncols() {
            None
        } else {
            Some(self.vectors(b))
        };
        let m = m.as_ref().map_or(self.q.as_ref(), |m| m.as_ref());
        if to == self.support.as_slice() {
            return m.to_owned();
        }
        // Row `i` of the start is the fit's row for light `to[i]`, or zero for a light the fit
        // did not reach, copied column by column in parallel.
        let mut from = vec![usize::MAX; l];
        for (k, &light) in self.support.iter().enumerate() {
            from[light] = k;
        }
        map_columns(m, to.len(), true, |_, src, dst| {
            for (d, &light) in dst.iter_mut().zip(to) {
                let k = from[light];
                *d = if k == usize::MAX { 0.0 } else { src[k] };
            }
        })
    }
}

/// Number of leading terms of `lambda` (descending energies, a prefix of a spectrum whose
/// total is `total`) holding the fraction `energy`; `None` when the prefix does not. With
/// `complete` (the prefix is the whole spectrum) the count never fails.
pub(crate) fn count_for_energy(
    lambda: &[f64],
    total: f64,
    energy: f64,
    complete: bool,
) -> Option<usize> {
    if total <= 0.0 || lambda.is_empty() {
        return Some(1);
    }
    if energy >= 1.0 {
        // Numerical rank of the sample.
        let tol = lambda[0] * 1e-26;
        return Some(lambda.iter().filter(|&&x| x > tol).count().max(1));
    }
    let target = energy * total;
    let mut acc = 0.0;
    for (k, &x) in lambda.iter().enumerate() {
        acc += x;
        if acc >= target {
            return Some(k + 1);
        }
    }
    complete.then_some(lambda.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::operator::GramF32;
    use crate::dense::{gather_rows, scatter_rows};
    use crate::test_matrices::{conditioned, falling_rows};
    use rand::SeedableRng;

    /// A warm start kept unrotated ([`Warm`]) hands the next fit the span of the Ritz vectors
    /// where all of it fits and the leading Ritz vectors `Q U` where it does not, on a support
    /// that has grown by lights the fit did not see (zero rows there); the same start rotated
    /// or not gives the next fit the same Ritz values.
    #[test]
    fn a_warm_start_is_the_span_or_the_leading_ritz_vectors() -> Result<(), CompressError> {
        let (a, b, l) = (60, 24, 80);
        let f = conditioned(200, a, 1e4, 11);
        let g = matmul(f.as_ref().transpose(), f.as_ref());
        let mut rng = Pcg64::seed_from_u64(2);
        let RitzBlock { q, u, .. } = ritz(|q| matmul(g.as_ref(), q), a, b, None, 2, &mut rng)?;
        // The fit saw 60 of the 80 lights (every even one, and the odd ones below 40); the
        // next fit sees all of them.
        let mut support: Vec<usize> = (0..a).map(|i| i * 2 % l + i * 2 / l).collect();
        support.sort_unstable();
        let grown: Vec<usize> = (0..l).collect();
        let w = Warm {
            q: q.clone(),
            u: u.clone(),
            support: support.clone(),
            n: 10,
        };
        let v = matmul(q.as_ref(), u.as_ref());
        let on_grown =
            |m: MatRef<'_, f64>| gather_rows(scatter_rows(m, &support, l).as_ref(), &grown);
        // Fewer columns than the fit: the leading Ritz vectors themselves.
        let lead = w.start(8, &grown, l);
        let want = on_grown(v.as_ref().subcols(0, 8));
        assert!((&lead - &want).norm_max() < 1e-14);
        // All of it: `Q`, whose span is that of `Q U` (equal projectors), and zero on the lights
        // the fit did not see.
        let all = w.start(b + 5, &grown, l);
        assert_eq!(all.ncols(), b);
        let va = on_grown(v.as_ref());
        let p1 = matmul(all.as_ref(), all.as_ref().transpose());
        let p2 = matmul(va.as_ref(), va.as_ref().transpose());
        assert!((&p1 - &p2).norm_max() < 1e-12);
        for (i, &light) in grown.iter().enumerate() {
            if !support.contains(&light) {
                assert_eq!(all.row(i).norm_max(), 0.0, "light {light}");
            }
        }
        // The next fit from either start: the same Ritz values to rounding.
        let g2 = {
            let big = gather_rows(
                scatter_rows(f.as_ref().transpose(), &support, l).as_ref(),
                &grown,
            );
            matmul(big.as_ref(), big.as_ref().transpose())
        };
        let next = |start: MatRef<'_, f64>| {
            let mut rng = Pcg64::seed_from_u64(3);
            ritz(
                |q| matmul(g2.as_ref(), q),
                l,
                b + 5,
                Some(start),
                2,
                &mut rng,
            )
        };
        let l1 = next(all.as_ref())?.lambda;
        let l2 = next(va.as_ref())?.lambda;
        for (x, y) in l1.iter().zip(&l2) {
            assert!((x - y).abs() <= 1e-10 * l1[0], "{x} against {y}");
        }
        assert_eq!(w.vectors(3).ncols(), 3);
        Ok(())
    }

    /// The subspace iteration with every product in f32 ([`GramF32`]) against the same
    /// iteration in f64 and the exact eigenvalues, on the Gram of non-negative rows (transport)
    /// whose spectrum falls over 10¹⁰, at scales 1, 10⁻³⁰ and 10³⁰, with fewer columns than
    /// the rank (so that convergence matters): the leading energies of the f32 route stay
    /// within 10⁻⁷ of the total of the f64 route's (the bound the f32 operator's use relies on,
    /// `basis::F32_OPERATOR_MIN_TAIL`), the f64 route gives at most the exact energies (a
    /// Rayleigh–Ritz step on any subspace gives lower bounds), and the counts for an energy
    /// fraction are the same on both routes. The f32 operator built from a lower triangle
    /// alone is the same, bit for bit, as the one built from the symmetric matrix.
    #[test]
    fn the_f32_operator_finds_the_f64_ritz_values() -> Result<(), CompressError> {
        let (l, b) = (300, 90);
        let (coef, pat) = falling_rows(l);
        let f = matmul(coef.as_ref(), pat.as_ref());
        let exact = {
            let g = matmul(f.as_ref().transpose(), f.as_ref());
            crate::dense::descending_eigenvalues(g.as_ref(), "test")?
        };
        for scale in [1.0, 1e-30, 1e30] {
            let g = matmul(f.as_ref().transpose(), f.as_ref()) * faer::Scale(scale * scale);
            let g32 = GramF32::from_lower(g.as_ref());
            let lower = Mat::from_fn(l, l, |i, j| if i >= j { g[(i, j)] } else { f64::NAN });
            let from_lower = GramF32::from_lower(lower.as_ref());
            assert_eq!(from_lower.unscale(), g32.unscale());
            assert_eq!(from_lower.a().nrows(), l);
            assert!((0..l).all(|j| {
                (0..l).all(|i| from_lower.a()[(i, j)].to_bits() == g32.a()[(i, j)].to_bits())
            }));
            // The entries: scaled by a power of two, rounded, below 2⁻⁶⁰ zero.
            assert!((0..l).all(|j| (0..l).all(|i| {
                let x = g[(i, j)] / g32.unscale();
                g32.a()[(i, j)]
                    == if x.abs() < 2f64.powi(-60) {
                        0.0
                    } else {
                        x as f32
                    }
            })));
            // Every product in f64, then every product in f32.
            let mut routes = Vec::new();
            for f32_route in [false, true] {
                let mut rng = Pcg64::seed_from_u64(5);
                let apply = |q: MatRef<'_, f64>| {
                    if f32_route {
                        g32.apply(q)
                    } else {
                        matmul(g.as_ref(), q)
                    }
                };
                routes.push(ritz(apply, l, b, None, 2, &mut rng)?.lambda);
            }
            let total: f64 = exact.iter().sum::<f64>() * scale * scale;
            for n in [10, 30, 60] {
                let ex: f64 = exact[..n].iter().sum::<f64>() * scale * scale;
                let e: Vec<f64> = routes.iter().map(|r| r[..n].iter().sum()).collect();
                assert!(
                    (e[0] - e[1]).abs() <= 1e-7 * total,
                    "scale {scale:e}, n {n}: {:e} in f32 against {:e}",
                    e[1],
                    e[0]
                );
                // In f64 the Ritz values are the energies the vectors capture, so they sum to
                // at most the top eigenvalues.
                assert!(e[0] <= ex * (1.0 + 1e-12));
            }
            for energy in [0.99, 1.0 - 1e-4, 1.0 - 1e-6] {
                let n: Vec<_> = routes
                    .iter()
                    .map(|r| count_for_energy(r, total, energy, false))
                    .collect();
                assert!(n[0].is_some() && n[1] == n[0], "{n:?}");
            }
        }
        Ok(())
    }
}
