//! Dense-matrix helpers on top of [`faer`]: products, copies and the fixed parallel split.
//!
//! faer is a maintained pure-Rust crate with a blocked, parallel f64 matmul, a divide-and-conquer
//! SVD and a self-adjoint eigensolver whose accuracy matches LAPACK's, no system BLAS to link,
//! and a Rayon backend that composes with the tile parallelism of the pipeline.

use faer::{Accum, Mat, MatRef, Par, Side};

use crate::CompressError;

/// Tasks that faer splits each parallel product and factorisation into: a constant, not the
/// core count. faer's QR and SVD round differently when the same matrix is split into 1, 2 or
/// 7 tasks (its matmul and eigensolver do not), so with the core count the model would depend
/// on the machine, and a bake resumed with another `RAYON_NUM_THREADS` would not finish the
/// model the interrupted run was writing. With a fixed split the bits are the same on any
/// rayon pool (`tests/threads.rs`); 16 tasks keep 16 cores busy.
pub const FAER_TASKS: usize = 16;

/// faer's parallelism: [`FAER_TASKS`] rayon tasks.
pub(crate) fn par() -> Par {
    Par::rayon(FAER_TASKS)
}

/// Products of at most this many multiply-adds run on the calling thread.
const SEQ_PRODUCT_MAX: usize = 1 << 22;

/// [`par`] for an `m × k` by `k × n` product, or [`Par::Seq`] for a small one, whose rayon
/// task scheduling would cost more than the product. A product's bits do not depend on the
/// split.
pub(crate) fn par_for(m: usize, k: usize, n: usize) -> Par {
    if m.saturating_mul(k).saturating_mul(n) <= SEQ_PRODUCT_MAX {
        Par::Seq
    } else {
        par()
    }
}

/// Points faer's global setting, which its high-level factorisations (`qr`, `thin_svd`,
/// `self_adjoint_eigen`) read, at [`par`]. Called on entry to every public function that
/// factorises.
pub(crate) fn fix_parallelism() {
    faer::set_global_parallelism(par());
}

/// `A · B` in f64.
pub(crate) fn matmul(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::<f64>::zeros(a.nrows(), b.ncols());
    let par = par_for(a.nrows(), a.ncols(), b.ncols());
    faer::linalg::matmul::matmul(c.as_mut(), Accum::Replace, a, b, 1.0, par);
    c
}

/// `A · B` in f32.
pub(crate) fn matmul32(a: MatRef<'_, f32>, b: MatRef<'_, f32>) -> Mat<f32> {
    let mut c = Mat::<f32>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(c.as_mut(), Accum::Replace, a, b, 1.0, par());
    c
}

/// `y += Fᵀ (F q)`.
pub(crate) fn add_gram_product(y: &mut Mat<f64>, f: MatRef<'_, f64>, q: MatRef<'_, f64>) {
    let fq = matmul(f, q);
    faer::linalg::matmul::matmul(
        y.as_mut(),
        Accum::Add,
        f.transpose(),
        fq.as_ref(),
        1.0,
        par(),
    );
}

/// The lower triangle of the Gram matrix `X Xᵀ` of `x`'s rows, or with `cols` `XᵀX` of its
/// columns, the upper triangle zero: what the symmetric eigen solvers read (`Side::Lower`),
/// in half the flops of the whole product.
pub(crate) fn gram_lower(x: MatRef<'_, f64>, cols: bool) -> Mat<f64> {
    use faer::linalg::matmul::triangular::{self, BlockStructure};
    let x = if cols { x.transpose() } else { x };
    let m = x.nrows();
    let mut c = Mat::<f64>::zeros(m, m);
    triangular::matmul(
        c.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        x,
        BlockStructure::Rectangular,
        x.transpose(),
        BlockStructure::Rectangular,
        1.0,
        par_for(m, x.ncols(), m),
    );
    c
}

/// The eigenvalues of the symmetric `m` (its lower triangle), descending; `what` names the
/// factorisation in the error.
pub(crate) fn descending_eigenvalues(
    m: MatRef<'_, f64>,
    what: &'static str,
) -> Result<Vec<f64>, CompressError> {
    let mut ev = m
        .self_adjoint_eigenvalues(Side::Lower)
        .map_err(|_| CompressError::Factorization { what })?;
    ev.reverse();
    Ok(ev)
}

/// Copies rows `rows` of `x` into a new matrix, column by column along contiguous slices.
pub(crate) fn gather_rows(x: MatRef<'_, f64>, rows: &[usize]) -> Mat<f64> {
    map_columns(x, rows.len(), false, |_, src, to| {
        for (d, &r) in to.iter_mut().zip(rows) {
            *d = src[r];
        }
    })
}

/// The columns `cols` of `m`.
pub(crate) fn gather_cols(m: MatRef<'_, f64>, cols: &[usize]) -> Mat<f64> {
    Mat::from_fn(m.nrows(), cols.len(), |i, j| m[(i, cols[j])])
}

/// An `l`-row matrix with row `rows[i]` = row `i` of `m` and zeros elsewhere.
pub(crate) fn scatter_rows(m: MatRef<'_, f64>, rows: &[usize], l: usize) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(l, m.ncols());
    for (j, col) in out.col_iter_mut().enumerate() {
        let to = col_slice_mut(col);
        for (&r, &v) in rows.iter().zip(m.col(j).iter()) {
            to[r] = v;
        }
    }
    out
}

/// The columns `order[j]` of `m`, in that order.
pub(crate) fn columns(m: MatRef<'_, f64>, order: &[usize]) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(m.nrows(), order.len());
    for (j, mut col) in out.col_iter_mut().enumerate() {
        col.copy_from(m.col(order[j]));
    }
    out
}

/// `x / scale`, element by element (the same divisions as an element-wise `from_fn`, column by
/// column).
pub(crate) fn divided(x: MatRef<'_, f64>, scale: f64) -> Mat<f64> {
    map_columns(x, x.nrows(), false, |_, src, to| {
        for (d, &v) in to.iter_mut().zip(src) {
            *d = v / scale;
        }
    })
}

/// A contiguous column (every column of an owned matrix is) as a slice.
pub(crate) fn col_slice<'a, T>(c: faer::ColRef<'a, T>) -> &'a [T] {
    c.try_as_col_major().expect("contiguous").as_slice()
}

/// A contiguous column (every column of an owned matrix is) as a mutable slice.
pub(crate) fn col_slice_mut<'a, T>(c: faer::ColMut<'a, T>) -> &'a mut [T] {
    c.try_as_col_major_mut().expect("contiguous").as_slice_mut()
}

/// A `rows × x.ncols()` matrix whose column `j` is written by `fill(j, column j of x, column
/// j)`, both as contiguous slices (a strided `x` is copied first); the columns in parallel
/// with `parallel` (for large matrices outside the tile pass's parallel tiles).
pub(crate) fn map_columns<S, D>(
    x: MatRef<'_, S>,
    rows: usize,
    parallel: bool,
    fill: impl Fn(usize, &[S], &mut [D]) + Sync,
) -> Mat<D>
where
    S: faer::traits::ComplexField + Sync,
    D: faer::traits::ComplexField + Send,
{
    let owned;
    let x = match x.try_as_col_major() {
        Some(c) => c,
        None => {
            owned = x.to_owned();
            owned
                .as_ref()
                .try_as_col_major()
                .expect("an owned matrix is column-major")
        }
    };
    let mut out = Mat::<D>::zeros(rows, x.ncols());
    let write = |(j, col): (usize, faer::ColMut<'_, D>)| {
        let to = col_slice_mut(col);
        fill(j, x.col(j).as_slice(), to);
    };
    if parallel {
        use rayon::prelude::*;
        out.as_mut().par_col_iter_mut().enumerate().for_each(write);
    } else {
        out.col_iter_mut().enumerate().for_each(write);
    }
    out
}

/// Row-major f32 copy of the first `k` columns of `m`.
pub(crate) fn to_f32_rows(m: MatRef<'_, f64>, k: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(m.nrows() * k);
    for i in 0..m.nrows() {
        for j in 0..k {
            out.push(m[(i, j)] as f32);
        }
    }
    out
}

/// The smallest entry `2⁻⁶⁰` that the f32 routes keep after scaling a matrix to a largest entry
/// in `[½, 1)`: with unit-scaled operands every product is then a normal f32 (subnormal
/// operands run tens of times slower), and what is dropped is below `10⁻³⁶` of the largest
/// product.
pub(crate) const F32_FLOOR: f64 = 1.0 / (1u64 << 60) as f64;

/// The power of two `2^e` that takes `big` into `[½, 1)`, as `(e, 2^-e)`.
pub(crate) fn scale_of(big: f64) -> (i32, f64) {
    let exponent = if big > 0.0 {
        (big.log2().floor() as i32 + 1).clamp(-1000, 1000)
    } else {
        0
    };
    (exponent, 2f64.powi(-exponent))
}

/// `a` with column `j` multiplied by `scale(j)`, in f32, entries below [`F32_FLOOR`] set to
/// zero.
pub(crate) fn to_f32_floored(a: MatRef<'_, f64>, scale: impl Fn(usize) -> f64 + Sync) -> Mat<f32> {
    map_columns(a, a.nrows(), true, |j, src, to| {
        let s = scale(j);
        for (d, &v) in to.iter_mut().zip(src) {
            let v = v * s;
            *d = if v.abs() < F32_FLOOR { 0.0 } else { v as f32 };
        }
    })
}
