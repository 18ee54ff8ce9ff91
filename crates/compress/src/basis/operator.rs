//! The light Gram in f32 for the subspace iteration's products, which then run at twice the
//! f64 rate.

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef};
use rayon::prelude::*;

use crate::basis::gram::fill_symmetric;
use crate::basis::sample::Batch;
use crate::dense::{
    F32_FLOOR, col_slice_mut, map_columns, matmul32, par, scale_of, to_f32_floored,
};

/// A symmetric non-negative operator in f32, scaled by a power of two to a largest entry in
/// `[½, 1)` with entries below [`F32_FLOOR`] of it set to zero, so that with the unit columns
/// of a power step every product is a normal f32.
pub(crate) struct GramF32 {
    /// The `n × n` matrix.
    a: Mat<f32>,
    /// `2^e`: the operator is `unscale · a`.
    unscale: f64,
}

impl GramF32 {
    /// The f32 image of the symmetric matrix whose lower triangle is that of `g` (the upper
    /// one is not read), without an f64 copy of the whole matrix.
    pub(crate) fn from_lower(g: MatRef<'_, f64>) -> GramF32 {
        let n = g.nrows();
        let big = (0..g.ncols())
            .map(|j| g.col(j).subrows(j, n - j).norm_max())
            .fold(0.0, f64::max);
        let (exponent, scale) = scale_of(big);
        let mut a = Mat::<f32>::zeros(n, n);
        fill_symmetric(g, a.as_mut(), |x| {
            let v = x * scale;
            if v.abs() < F32_FLOOR { 0.0 } else { v as f32 }
        });
        GramF32 {
            a,
            unscale: 2f64.powi(exponent),
        }
    }

    /// The scaled matrix.
    #[cfg(test)]
    pub(crate) fn a(&self) -> MatRef<'_, f32> {
        self.a.as_ref()
    }

    /// The factor the scaled matrix is off by.
    #[cfg(test)]
    pub(crate) fn unscale(&self) -> f64 {
        self.unscale
    }

    /// Adds `HᵀH` of the held-out rows of every batch in `batches` (on the lights `pos` maps
    /// to this operator's rows, see [`crate::basis::gram::positions`]), in the operator's
    /// scale: f32 products over each batch's held rows, each batch scaled by a power of two so
    /// that no product is subnormal.
    pub(crate) fn add_held_out(&mut self, batches: &[Batch], pos: &[usize]) {
        let n = self.a.nrows();
        let mut part = Mat::<f32>::zeros(n, n);
        for k in batches.iter().filter(|k| !k.hold.is_empty()) {
            // (`support × rows`: its transpose holds the rows.)
            let (ht, h_exp) = k.held_out_t32(pos, n);
            triangular::matmul(
                part.as_mut(),
                BlockStructure::TriangularLower,
                Accum::Replace,
                ht.as_ref(),
                BlockStructure::Rectangular,
                ht.as_ref().transpose(),
                BlockStructure::Rectangular,
                1.0,
                par(),
            );
            // part · 2^(2 h_exp) in the operator's units (÷ unscale).
            let factor = (2f64.powi(2 * h_exp) / self.unscale) as f32;
            self.a
                .as_mut()
                .par_col_iter_mut()
                .enumerate()
                .for_each(|(j, col)| {
                    let to = col_slice_mut(col);
                    for (i, t) in to.iter_mut().enumerate() {
                        let v = if i >= j { part[(i, j)] } else { part[(j, i)] };
                        *t += v * factor;
                    }
                });
        }
    }

    /// `A q` with `q`'s columns scaled to unit length and back (the span is what a power step
    /// keeps; the scaling keeps the f32 products normal).
    pub(crate) fn apply(&self, q: MatRef<'_, f64>) -> Mat<f64> {
        let norms: Vec<f64> = (0..q.ncols()).map(|j| q.col(j).norm_l2()).collect();
        let inv: Vec<f64> = norms
            .iter()
            .map(|&n| if n > 0.0 { 1.0 / n } else { 0.0 })
            .collect();
        let q32 = to_f32_floored(q, |j| inv[j]);
        let y = matmul32(self.a.as_ref(), q32.as_ref());
        map_columns(y.as_ref(), y.nrows(), true, |j, src, to| {
            let back = self.unscale * norms[j];
            for (d, &v) in to.iter_mut().zip(src) {
                *d = v as f64 * back;
            }
        })
    }
}
