//! The exact global loss `‖T − X V_gᵀ‖²_F = ‖T‖² − 2‖X‖² + Σ x G xᵀ` of rows projected on
//! the stored global basis, through its Gram matrix `G = V_gᵀ V_g` (docs/design.md §5.4): the
//! f32 rounding of `V_g` leaves `G` a few 10⁻⁸ from the identity, and the budget accounts for it.

use faer::{Mat, MatRef};

use crate::dense::matmul;

/// `G = VᵀV` of the stored (f32-rounded) global basis, for the exact global loss.
#[derive(Debug)]
pub(crate) struct BasisGram {
    /// `VᵀV` (`N × N`).
    pub g: Mat<f64>,
}

impl BasisGram {
    /// The Gram matrix of `v`'s columns.
    pub(crate) fn of(v: MatRef<'_, f64>) -> BasisGram {
        BasisGram::new(matmul(v.transpose(), v))
    }

    /// Wraps a Gram matrix `g`.
    pub(crate) fn new(g: Mat<f64>) -> BasisGram {
        BasisGram { g }
    }

    /// `x_i G x_iᵀ` for every row `x_i` of `x`: the squared norm of the row reconstructed
    /// through a not-quite-orthonormal basis.
    pub(crate) fn quad_rows(&self, x: MatRef<'_, f64>) -> Vec<f64> {
        let (p, n) = (x.nrows(), x.ncols());
        let mut out = vec![0.0f64; p];
        if p == 0 || n == 0 {
            return out;
        }
        let xg = matmul(x, self.g.as_ref());
        for j in 0..n {
            for (i, q) in out.iter_mut().enumerate() {
                *q += xg[(i, j)] * x[(i, j)];
            }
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

    /// The loss through `G` is the loss of reconstructing the rows themselves, `‖T − T V Vᵀ‖²`,
    /// for a basis that is orthonormal only to f32 rounding and for one 10⁻³ off orthonormal,
    /// on rows whose entries span 10¹⁰, at scales 1, 10⁻¹⁴⁰ and 10¹⁴⁰.
    #[test]
    fn the_loss_through_the_basis_gram_is_the_reconstruction_loss() {
        let (l, n, p) = (120, 30, 40);
        let mut rng = Pcg64::seed_from_u64(7);
        let q = householder_q(Mat::from_fn(l, n, |_, _| rng.random_range(-1.0..1.0)).as_ref());
        for off in [0.0, 1e-3] {
            let v = Mat::from_fn(l, n, |i, j| {
                (q[(i, j)] * (1.0 + off * (i % 3) as f64)) as f32 as f64
            });
            let gram = BasisGram::of(v.as_ref());
            for scale in [1.0, 1e-140, 1e140] {
                let t = Mat::from_fn(p, l, |i, j| {
                    scale * rng.random_range(0.0..1.0) * 10f64.powi(((i + j) % 11) as i32 - 5)
                });
                let x = matmul(t.as_ref(), v.as_ref());
                let r = &t - matmul(x.as_ref(), v.as_ref().transpose());
                let want = r.squared_norm_l2();
                let got = global_loss2(t.squared_norm_l2(), x.as_ref(), &gram);
                assert!(
                    (got - want).abs() <= 1e-9 * t.squared_norm_l2(),
                    "off {off}, scale {scale:e}: {got:e} against {want:e}"
                );
            }
        }
    }
}
