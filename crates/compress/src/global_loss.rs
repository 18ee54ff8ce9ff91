//! The exact global loss `‖T − X V_gᵀ‖²_F = ‖T‖² − 2‖X‖² + Σ x G xᵀ` of rows projected on
//! the stored global basis, through its Gram matrix `G = V_gᵀ V_g` (DESIGN §5.4): the f32
//! rounding of `V_g` leaves `G` a few 10⁻⁸ from the identity, and the budget accounts for it.

use faer::{Mat, MatRef};

use crate::dense::{col_slice, map_columns, matmul, par_for};

/// `G = VᵀV` of the stored (f32-rounded) global basis, for the exact global loss, and
/// `G − I` in f32 where it is small enough for [`BasisGram::quad_rows`]'s fast route.
#[derive(Debug)]
pub(crate) struct BasisGram {
    /// `VᵀV` (`N × N`).
    pub g: Mat<f64>,
    /// `G − I` in f32, when every entry is at most [`GRAM_DEV_MAX`].
    dev: Option<Mat<f32>>,
}

/// Largest `|G − I|` entry for which [`BasisGram::quad_rows`] computes `x (G − I) xᵀ` in f32.
/// The rounding of an orthonormal basis to f32 leaves ~10⁻⁸; at 10⁻⁴ the f32 term's rounding
/// (~10⁻⁶ of itself) stays ~10⁻¹⁰ of `‖x‖²`.
pub(crate) const GRAM_DEV_MAX: f64 = 1e-4;

impl BasisGram {
    /// The Gram matrix of `v`'s columns.
    pub(crate) fn of(v: MatRef<'_, f64>) -> BasisGram {
        BasisGram::new(matmul(v.transpose(), v))
    }

    /// Wraps a Gram matrix `g`.
    pub(crate) fn new(g: Mat<f64>) -> BasisGram {
        let n = g.nrows();
        let dev = |i: usize, j: usize| g[(i, j)] - if i == j { 1.0 } else { 0.0 };
        let small = (0..n).all(|j| (0..n).all(|i| dev(i, j).abs() <= GRAM_DEV_MAX));
        let dev = small.then(|| Mat::from_fn(n, n, |i, j| dev(i, j) as f32));
        BasisGram { g, dev }
    }

    /// `x_i G x_iᵀ` for every row `x_i` of `x`: the squared norm of the row reconstructed
    /// through a not-quite-orthonormal basis. Where `G − I` is small this is
    /// `‖x_i‖² + x_i (G − I) x_iᵀ`, the first term in f64 and the second, at most
    /// `N ·` [`GRAM_DEV_MAX`] `‖x_i‖²` (~10⁻⁸ of it for a rounded orthonormal basis), by an
    /// f32 product on each row scaled to a unit largest entry: its rounding (~10⁻⁶ of itself)
    /// leaves every value within ~10⁻¹³ of `‖x_i‖²` of the f64 product's.
    pub(crate) fn quad_rows(&self, x: MatRef<'_, f64>) -> Vec<f64> {
        let (p, n) = (x.nrows(), x.ncols());
        let mut out = vec![0.0f64; p];
        if p == 0 || n == 0 {
            return out;
        }
        let Some(dev) = &self.dev else {
            let xg = matmul(x, self.g.as_ref());
            for j in 0..n {
                for (i, q) in out.iter_mut().enumerate() {
                    *q += xg[(i, j)] * x[(i, j)];
                }
            }
            return out;
        };
        // Along contiguous column slices rather than by bounds-checked element indexing; the
        // same operations in the same order, so the same bits.
        let owned;
        let x = match x.try_as_col_major() {
            Some(_) => x,
            None => {
                owned = x.to_owned();
                owned.as_ref()
            }
        };
        let mut scale = vec![0.0f64; p];
        for j in 0..n {
            for (s, &v) in scale.iter_mut().zip(col_slice(x.col(j))) {
                *s = s.max(v.abs());
            }
        }
        let inv: Vec<f64> = scale
            .iter()
            .map(|&s| if s > 0.0 { 1.0 / s } else { 0.0 })
            .collect();
        let xf = map_columns(x, p, false, |_, src, to: &mut [f32]| {
            for ((d, &v), &r) in to.iter_mut().zip(src).zip(&inv) {
                *d = (v * r) as f32;
            }
        });
        let mut y = Mat::<f32>::zeros(p, n);
        faer::linalg::matmul::matmul(
            y.as_mut(),
            faer::Accum::Replace,
            xf.as_ref(),
            dev.as_ref(),
            1.0f32,
            par_for(p, n, n),
        );
        let mut small = vec![0.0f64; p];
        for j in 0..n {
            let yc = col_slice(y.col(j));
            let fc = col_slice(xf.col(j));
            for ((o, sm), ((&xv, &yv), &fv)) in out
                .iter_mut()
                .zip(small.iter_mut())
                .zip(col_slice(x.col(j)).iter().zip(yc).zip(fc))
            {
                *o += xv * xv;
                *sm += yv as f64 * fv as f64;
            }
        }
        for ((q, d), s) in out.iter_mut().zip(small).zip(scale) {
            *q += d * s * s;
        }
        out
    }

    /// `Σ_rows x G xᵀ` ([`BasisGram::quad_rows`] summed).
    pub(crate) fn quad_sum(&self, x: MatRef<'_, f64>) -> f64 {
        self.quad_rows(x).iter().sum()
    }
}

/// `‖T − X Vᵀ‖² = ‖T‖² − 2‖X‖² + Σ x G xᵀ` for `X = T V` and `G = VᵀV` (exact for any `V`).
pub(crate) fn global_loss2(norm2: f64, x: MatRef<'_, f64>, gram: &BasisGram) -> f64 {
    loss2_of(norm2, x, gram.quad_sum(x))
}

/// [`global_loss2`] with `Σ x G xᵀ` given.
pub(crate) fn loss2_of(norm2: f64, x: MatRef<'_, f64>, quad: f64) -> f64 {
    (norm2 - 2.0 * x.squared_norm_l2() + quad).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qr::householder_q;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// The quadratic forms `x G xᵀ` of a rounded orthonormal basis through `G − I` in f32,
    /// against the f64 product: within 1e-13 of `‖x‖²` on every row, for rows whose entries
    /// span 10¹⁰ (across and within rows) and at scales 10⁻¹⁴⁰ and 10¹⁴⁰ (no over- or
    /// underflow), zero rows exactly 0; a Gram matrix far from I takes the f64 route, exactly.
    #[test]
    fn quadratic_forms_through_the_f32_deviation_match_the_f64_ones() {
        let (l, n, p) = (300, 60, 40);
        let mut rng = Pcg64::seed_from_u64(7);
        let q = householder_q(Mat::from_fn(l, n, |_, _| rng.random_range(-1.0..1.0)).as_ref());
        let v = Mat::from_fn(l, n, |i, j| q[(i, j)] as f32 as f64);
        let gram = BasisGram::of(v.as_ref());
        assert!(gram.dev.is_some(), "a rounded orthonormal basis is near I");
        let f64_route = BasisGram {
            g: gram.g.clone(),
            dev: None,
        };
        for scale in [1.0, 1e-140, 1e140] {
            let x = Mat::from_fn(p, n, |i, j| {
                if i == 3 {
                    0.0
                } else {
                    scale * rng.random_range(-1.0..1.0) * 10f64.powi(((i + j) % 11) as i32 - 5)
                }
            });
            let fast = gram.quad_rows(x.as_ref());
            let exact = f64_route.quad_rows(x.as_ref());
            for i in 0..p {
                let norm2: f64 = (0..n).map(|j| x[(i, j)] * x[(i, j)]).sum();
                assert!(
                    (fast[i] - exact[i]).abs() <= 1e-13 * norm2,
                    "row {i} at {scale:e}: {} against {}",
                    fast[i],
                    exact[i]
                );
                assert!(fast[i].is_finite());
            }
            assert_eq!(fast[3], 0.0);
        }
        let far = BasisGram::new(Mat::from_fn(n, n, |i, j| if i == j { 1.001 } else { 0.0 }));
        assert!(far.dev.is_none());
        let x = Mat::from_fn(p, n, |i, j| (i + 2 * j) as f64);
        let want: Vec<f64> = (0..p)
            .map(|i| (0..n).map(|j| 1.001 * x[(i, j)] * x[(i, j)]).sum::<f64>())
            .collect();
        for (a, b) in far.quad_rows(x.as_ref()).iter().zip(&want) {
            assert!((a - b).abs() <= 1e-12 * b);
        }
    }
}
