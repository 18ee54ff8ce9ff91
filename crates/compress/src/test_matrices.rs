//! Matrices and sources the unit tests share.

use faer::{Mat, MatRef};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::dense::matmul;
use crate::qr::householder_q;

/// `m × n` with singular values from 1 down to `1/kappa` (geometric), random singular
/// vectors.
pub(crate) fn conditioned(m: usize, n: usize, kappa: f64, seed: u64) -> Mat<f64> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut rand = |r, c| Mat::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0));
    let u = householder_q(rand(m, n).as_ref());
    let v = householder_q(rand(n, n).as_ref());
    let s = Mat::from_fn(n, n, |i, j| {
        if i == j {
            kappa.powf(-(i as f64) / (n as f64 - 1.0))
        } else {
            0.0
        }
    });
    matmul(
        matmul(u.as_ref(), s.as_ref()).as_ref(),
        v.as_ref().transpose(),
    )
}

/// 900 rows on `l` lights mixing 200 non-negative light patterns with random weights whose
/// scale falls geometrically to 10⁻⁵ (eigenvalues to about 10⁻¹⁰ of the largest): the
/// weights (`900 × 200`) and the patterns (`200 × l`).
pub(crate) fn falling_rows(l: usize) -> (Mat<f64>, Mat<f64>) {
    let (rows, k) = (900, 200);
    let mut rng = Pcg64::seed_from_u64(11);
    let pat = Mat::from_fn(k, l, |_, _| rng.random_range(0.0..1.0f64).powi(3));
    let coef = Mat::from_fn(rows, k, |_, j| {
        rng.random_range(0.0..1.0f64) * 10f64.powf(-5.0 * j as f64 / (k - 1) as f64)
    });
    (coef, pat)
}

/// A `w × h` source with `l` lights, every pixel active, entry `(pixel, light)` from `f`
/// in row-major order.
pub(crate) fn dense(
    w: usize,
    h: usize,
    l: usize,
    mut f: impl FnMut(usize, usize) -> f32,
) -> crate::DenseSource {
    crate::DenseSource {
        width: w,
        height: h,
        lights: l,
        t: (0..w * h * l).map(|i| f(i / l, i % l)).collect(),
        mask: Vec::new(),
    }
}

/// The largest entry of `QᵀQ − I`.
pub(crate) fn orthogonality(q: MatRef<'_, f64>) -> f64 {
    let g = matmul(q.transpose(), q);
    let mut e = 0.0f64;
    for i in 0..g.nrows() {
        for j in 0..g.ncols() {
            e = e.max((g[(i, j)] - f64::from(u8::from(i == j))).abs());
        }
    }
    e
}
