//! The randomized block subspace iteration for the leading eigenpairs of the light Gram, and
//! the choice of N from its Ritz values.
//!
//! Only the leading `N ≪ l` eigenvectors are needed, so there is no dense `l × l` eigen
//! decomposition: `b ≈ 1.25 N` columns, a few power steps re-orthonormalised by Cholesky QR,
//! then a Rayleigh–Ritz step (or a Nyström step on the last power step's product),
//! warm-started from the previous sample's basis.

use faer::{Mat, MatRef, Side};
use rand::Rng;
use rand_pcg::Pcg64;

use crate::CompressError;
use crate::dense::{col_slice, col_slice_mut, map_columns, matmul, par};
use crate::qr::{chol_qr_r, condition, orthonormalise};

/// Randomized block subspace iteration for the leading eigenpairs of a symmetric positive
/// semi-definite `l × l` operator `apply`: `b` columns (the columns of `warm` first, then
/// uniform random ones), `iters` power steps with re-orthonormalisation, then a Rayleigh–Ritz
/// step, or with `nystrom` (and `iters ≥ 1`) a Nyström step on the last power step's product
/// instead ([`nystrom_block`]: no product with step `None`, unless it breaks down). Returns the
/// orthonormal block `Q` (`l × b`), the orthogonal `U` (`b × b`) whose product `Q U` holds the
/// `b` Ritz vectors, and their Ritz values, descending; where the Rayleigh–Ritz product
/// (`apply` with step `None`) is exact, the sum of the first `k` Ritz values is the energy the
/// first `k` vectors capture exactly (and at most the true top-`k` eigenvalue sum); the
/// Nyström values are at most those energies where the power steps are exact.
pub(crate) fn ritz(
    apply: impl Fn(MatRef<'_, f64>, Option<usize>) -> Mat<f64>,
    l: usize,
    b: usize,
    warm: Option<MatRef<'_, f64>>,
    iters: usize,
    nystrom: bool,
    rng: &mut Pcg64,
) -> Result<RitzBlock, CompressError> {
    let b = b.clamp(1, l);
    let w = warm.map_or(0, |w| w.ncols().min(b));
    // Only the basis the Rayleigh–Ritz step projects on must be orthonormal to rounding; the
    // ones before it need the span and a good conditioning. The starting block has that
    // already once its random columns have unit length: the warm ones are orthonormal, and
    // random directions in `l ≥ b` dimensions are nearly orthogonal to them and to each other
    // (`κ ≤ (1 + √(b/l)) / (1 − √(b/l))`, about 3 for the default scene's cold start), so it
    // goes to the first product without a QR pass.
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
        let y = apply(q.as_ref(), Some(k));
        if nystrom
            && k + 1 == iters
            && let Some(mut block) = nystrom_block(q.as_ref(), y.as_ref())?
        {
            block.products = iters;
            // The power steps' passes before the Nyström step's own.
            block.passes += iters - 1;
            return Ok(block);
        }
        q = if k + 1 == iters {
            orthonormalise(y.as_ref())
        } else {
            condition(y.as_ref())
        };
    }
    let z = apply(q.as_ref(), None);
    let small = matmul(q.as_ref().transpose(), z.as_ref());
    let mut block = ritz_of(q, small, 0.0)?;
    block.products = iters + 1;
    block.passes = iters + 1;
    Ok(block)
}

/// The Ritz block of `q` (orthonormal, `l × b`) from the `b × b` projected operator `small`
/// (symmetrised here), its eigenvalues less `shift`, clamped at 0; `products` is left 0.
fn ritz_of(q: Mat<f64>, small: Mat<f64>, shift: f64) -> Result<RitzBlock, CompressError> {
    let b = small.nrows();
    let small = Mat::from_fn(b, b, |i, j| 0.5 * (small[(i, j)] + small[(j, i)]));
    let evd = small
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "Rayleigh–Ritz eigen decomposition",
        })?;
    let sdiag = evd.S().column_vector();
    let lambda: Vec<f64> = (0..b).rev().map(|k| (sdiag[k] - shift).max(0.0)).collect();
    let u = Mat::from_fn(b, b, |i, j| evd.U()[(i, b - 1 - j)]);
    Ok(RitzBlock {
        q,
        u,
        lambda,
        products: 0,
        passes: 0,
        orthonormal: true,
    })
}

/// The shift of [`nystrom_block`], as a fraction of the largest column norm of `Y = A Q₁`
/// (about the largest eigenvalue): `2⁻²³`, the relative rounding of one f32 entry. It kept
/// `Q₁ᵀ Y_ν` positive definite in the unit test's rank-deficient case; where it does not, the
/// Cholesky factorisation fails and the Rayleigh–Ritz route serves. The eigenvalues it shifts
/// below about `2⁻²³ λ₁` are clamped at 0: they lie far below any `N`'s.
const NYSTROM_SHIFT: f64 = 1.0 / (1u64 << 23) as f64;

/// The Ritz block from the last power step's product `Y = A Q₁` alone, without the
/// Rayleigh–Ritz product `A Q₂` (one of the subspace iteration's three operator products):
/// the Nyström approximation `A ≈ Y (Q₁ᵀ Y)⁻¹ Yᵀ` of the positive semi-definite `A`
/// (Halko, Martinsson & Tropp 2011, §5.4), taken of `A + νI` for a small shift ν and ν then
/// subtracted from its eigenvalues (Tropp et al. 2017, Alg. 3), so that the rounding of the
/// f32 products cannot make `Q₁ᵀ Y` indefinite. With `Y_ν = Q₂ R` (Cholesky QR) and
/// `Q₁ᵀ Y_ν = L Lᵀ`, the approximation is `Q₂ K Kᵀ Q₂ᵀ` with `K = R L⁻ᵀ`, so its eigenvectors
/// are `Q₂ U` for the eigenvectors `U` of `K Kᵀ` (`b × b`): vectors in the span the
/// Rayleigh–Ritz step would use, `range(A Q₁)`, whose values bound the energies the vectors
/// capture from below in exact arithmetic (`A ⪰` its Nyström approximation), so `N` chosen on
/// them is never too small. `Q₁` need not be orthonormal (only of full rank). `None` where a
/// Cholesky factorisation breaks down: the caller then takes the Rayleigh–Ritz route.
fn nystrom_block(
    q1: MatRef<'_, f64>,
    y: MatRef<'_, f64>,
) -> Result<Option<RitzBlock>, CompressError> {
    let b = q1.ncols();
    let big = (0..b).map(|j| y.col(j).norm_l2()).fold(0.0f64, f64::max);
    if !(big.is_finite() && big > 0.0) {
        return Ok(None);
    }
    let nu = NYSTROM_SHIFT * big;
    let mut yn = y.to_owned();
    for j in 0..b {
        let from = col_slice(q1.col(j));
        for (d, &v) in col_slice_mut(yn.as_mut().col_mut(j)).iter_mut().zip(from) {
            *d += nu * v;
        }
    }
    if b == 0 || yn.nrows() < b {
        return Ok(None);
    }
    let bn = matmul(q1.transpose(), yn.as_ref());
    let bn = Mat::from_fn(b, b, |i, j| 0.5 * (bn[(i, j)] + bn[(j, i)]));
    let Some((q2, r, passes, probe)) = chol_qr_r(yn, 2, true, Some(NYSTROM_ORTH_MAX)) else {
        return Ok(None);
    };
    let Ok(llt) = bn.llt(Side::Lower) else {
        return Ok(None);
    };
    // Kᵀ = L⁻¹ Rᵀ.
    let mut kt = r.transpose().to_owned();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(llt.L(), kt.as_mut(), par());
    let m = matmul(kt.as_ref().transpose(), kt.as_ref());
    let mut block = ritz_of(q2, m, nu)?;
    block.orthonormal = probe.is_none_or(|p| p <= ORTHONORMAL_PROBE);
    block.passes = passes;
    Ok(Some(block))
}

/// How far from orthonormal ([`orthogonality_probe`]) the Nyström step lets its `Q₂` be after
/// one Cholesky QR pass, skipping the second (a fifth of a fit's `a b²` work). Its values are
/// then those of `Q₂ M Q₂ᵀ` to a relative
/// `‖Q₂ᵀQ₂ − I‖`, and its vectors `Q₂ U` orthonormal to the same: both far inside what choosing
/// N and warm-starting the next fit need. Where the probe is above [`ORTHONORMAL_PROBE`] the
/// basis that is used is made orthonormal again from its `N` columns
/// ([`crate::basis::BasisCache`]).
pub(crate) const NYSTROM_ORTH_MAX: f64 = 1e-5;

/// A `Q` whose [`orthogonality_probe`] is at most this counts as orthonormal to rounding: the
/// model stores the basis in f32, whose rounding leaves ~10⁻⁸.
const ORTHONORMAL_PROBE: f64 = 1e-10;

/// What [`ritz`] returns: the Ritz vectors are `Q U`.
pub(crate) struct RitzBlock {
    /// Orthonormal, `l × b`.
    pub q: Mat<f64>,
    /// Orthogonal, `b × b`, columns by descending Ritz value.
    pub u: Mat<f64>,
    /// The Ritz values, descending.
    pub lambda: Vec<f64>,
    /// Operator products made: `iters + 1`, or `iters` where the Nyström step finished.
    pub products: usize,
    /// Cholesky QR passes made: one per power step and two for the last, or one for the last
    /// where the Nyström step stopped after it.
    pub passes: usize,
    /// Whether `Q` is orthonormal to rounding ([`ORTHONORMAL_PROBE`]; else to
    /// [`NYSTROM_ORTH_MAX`]).
    pub orthonormal: bool,
}

/// The last subspace iteration's Ritz basis, kept unrotated: the Ritz vectors are `Q U`, and
/// forming them costs `2 a b²` flops, but a fit whose sample then grows for N's stability only
/// warm-starts the next one, which needs the span alone, and that is `Q`'s. The basis that is
/// used forms its `N` vectors only.
pub(crate) struct Warm {
    /// Orthonormal `a × b` (to [`NYSTROM_ORTH_MAX`] where not `orthonormal`), on `support`.
    pub q: Mat<f64>,
    /// `b × b` orthogonal, columns by descending Ritz value.
    pub u: Mat<f64>,
    /// The lit lights of the fit, ascending.
    pub support: Vec<usize>,
    /// The N chosen with it.
    pub n: usize,
    /// Whether `q` is orthonormal to rounding.
    pub orthonormal: bool,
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
        let RitzBlock { q, u, .. } =
            ritz(|q, _| matmul(g.as_ref(), q), a, b, None, 2, false, &mut rng)?;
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
            orthonormal: true,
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
                |q, _| matmul(g2.as_ref(), q),
                l,
                b + 5,
                Some(start),
                2,
                false,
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

    /// The subspace iteration with its power steps in f32 ([`GramF32`]) against the same
    /// iteration in f64 and the exact eigenvalues, on the Gram of non-negative rows (transport)
    /// whose spectrum falls over 10¹⁰, at scales 1, 10⁻³⁰ and 10³⁰, with fewer columns than
    /// the rank (so that convergence matters): with the first step in f32 the leading
    /// energies the Ritz vectors capture stay within 10⁻¹¹ of the total of the f64 route's,
    /// with both steps within 10⁻⁸ (the bound `F32_LAST_STEP_MIN_BUDGET` relies on), and with
    /// the Rayleigh–Ritz product in f32 as well within 10⁻⁷ (the route of the default
    /// tolerance, see `F32_LAST_STEP_MIN_BUDGET`); every route with
    /// that product in f64 gives at most the exact energies (a Rayleigh–Ritz step on any
    /// subspace gives lower bounds), and the counts for an energy fraction are the same on
    /// every route. The f32 operator built from a lower triangle alone is the same, bit for
    /// bit, as the one built from the symmetric matrix.
    #[test]
    fn f32_power_steps_find_the_f64_ritz_values() -> Result<(), CompressError> {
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
            let mut routes = Vec::new();
            // 0, 1 or 2 power steps in f32 with the Rayleigh–Ritz product in f64, then all
            // three products in f32.
            for fast in [0, 1, 2, 3] {
                let mut rng = Pcg64::seed_from_u64(5);
                let lambda = ritz(
                    |q, step| match step {
                        Some(k) if k < fast => g32.apply(q),
                        None if fast == 3 => g32.apply(q),
                        _ => matmul(g.as_ref(), q),
                    },
                    l,
                    b,
                    None,
                    2,
                    false,
                    &mut rng,
                )?
                .lambda;
                routes.push(lambda);
            }
            let total: f64 = exact.iter().sum::<f64>() * scale * scale;
            for n in [10, 30, 60] {
                let ex: f64 = exact[..n].iter().sum::<f64>() * scale * scale;
                let e: Vec<f64> = routes.iter().map(|r| r[..n].iter().sum()).collect();
                for (i, bound) in [(1, 1e-11), (2, 1e-8), (3, 1e-7)] {
                    assert!(
                        (e[0] - e[i]).abs() <= bound * total,
                        "scale {scale:e}, n {n}, {i} f32 products: {:e} against {:e}",
                        e[i],
                        e[0]
                    );
                }
                // With the Rayleigh–Ritz product in f64 the Ritz values are the energies the
                // vectors capture, so they sum to at most the top eigenvalues.
                assert!(e[..3].iter().all(|&e| e <= ex * (1.0 + 1e-12)));
            }
            for energy in [0.99, 1.0 - 1e-4, 1.0 - 1e-6] {
                let n: Vec<_> = routes
                    .iter()
                    .map(|r| count_for_energy(r, total, energy, false))
                    .collect();
                assert!(n[0].is_some() && n[1..].iter().all(|&m| m == n[0]), "{n:?}");
            }
        }
        Ok(())
    }

    /// The Nyström step ([`nystrom_block`]) against the Rayleigh–Ritz one on the same
    /// subspace iteration, with the power steps in f32 as in the default route, on the Gram of
    /// non-negative rows whose spectrum falls over 10¹⁰ (at scales 1, 10⁻³⁰ and 10³⁰) and on
    /// a rank-deficient one (rank 20, 40 columns, where `Q₁ᵀ A Q₁` is singular but for the
    /// shift): it makes one operator product fewer, its basis is orthonormal, its values are
    /// non-negative and, up to the f32 products' rounding (10⁻⁷ of the total), at most the
    /// energies its vectors capture of the exact operator, so that an `N` chosen on them is
    /// never short; and it needs at most 2 % more vectors than the Rayleigh–Ritz values for an
    /// energy fraction.
    #[test]
    fn the_nystrom_step_bounds_the_captured_energies_from_below() -> Result<(), CompressError> {
        let (l, b) = (300, 90);
        let (coef, pat) = falling_rows(l);
        let full = matmul(coef.as_ref(), pat.as_ref());
        let low = matmul(coef.as_ref().subcols(0, 20), pat.as_ref().subrows(0, 20));
        let cases = [
            (&full * faer::Scale(1e-30), b, 1e-30),
            (&full * faer::Scale(1e30), b, 1e30),
            (full, b, 1.0),
            (low, 40, 1.0),
        ];
        for (f, b, scale) in cases {
            let g = matmul(f.as_ref().transpose(), f.as_ref());
            let g32 = GramF32::from_lower(g.as_ref());
            let run = |nystrom: bool| {
                let mut rng = Pcg64::seed_from_u64(5);
                ritz(|q, _| g32.apply(q), l, b, None, 2, nystrom, &mut rng)
            };
            let rr = run(false)?;
            let ny = run(true)?;
            assert_eq!((rr.products, ny.products), (3, 2));
            let v = matmul(ny.q.as_ref(), ny.u.as_ref());
            let gram = matmul(v.as_ref().transpose(), v.as_ref());
            let dev = (&gram - Mat::<f64>::identity(b, b)).norm_max();
            let limit = if ny.orthonormal {
                1e-10
            } else {
                10.0 * NYSTROM_ORTH_MAX
            };
            assert!(dev < limit, "scale {scale:e}: {dev:e}");
            let captured = matmul(
                v.as_ref().transpose(),
                matmul(g.as_ref(), v.as_ref()).as_ref(),
            );
            let total: f64 = (0..l).map(|i| g[(i, i)]).sum();
            assert!(ny.lambda.iter().all(|&x| x >= 0.0));
            let mut sum = (0.0, 0.0);
            for (i, &x) in ny.lambda.iter().enumerate() {
                sum.0 += x;
                sum.1 += captured[(i, i)];
                assert!(
                    sum.0 <= sum.1 + 1e-7 * total,
                    "scale {scale:e}, {i}: {sum:?}"
                );
            }
            for energy in [0.99, 0.999, 1.0 - 1e-4] {
                let n_rr = count_for_energy(&rr.lambda, total, energy, false);
                let n_ny = count_for_energy(&ny.lambda, total, energy, false);
                let (Some(n_rr), Some(n_ny)) = (n_rr, n_ny) else {
                    panic!("scale {scale:e}, energy {energy}: {n_rr:?} {n_ny:?}");
                };
                assert!(
                    n_ny as f64 <= (n_rr as f64 * 1.02).ceil(),
                    "scale {scale:e}, energy {energy}: {n_ny} against {n_rr}"
                );
            }
        }
        Ok(())
    }
}
