//! The sample's estimate of the global loss `‖T (I − V_g V_gᵀ)‖²`: on the rows held out of
//! the fit (unbiased), or in-sample (optimistic, exact when every row is sampled).

use faer::{Mat, MatRef};

use crate::basis::gram::{LightGram, positions};
use crate::basis::sample::SampleRows;
use crate::dense::{gather_rows, matmul};
use crate::global_loss::{BasisGram, global_loss2};

/// `Σ_held-out ‖h (I − V Vᵀ)‖²` for the basis `v_support` on the lights `support` (ascending)
/// of `l`, with Gram `gram`.
pub(crate) fn held_out_loss2(
    rows: &SampleRows,
    l: usize,
    support: &[usize],
    v_support: MatRef<'_, f64>,
    gram: &BasisGram,
) -> f64 {
    let x = hold_times(rows, l, support, v_support);
    global_loss2(rows.norm2_hold, x.as_ref(), gram)
}

/// `H Q` over the held-out rows (`h × b`), for `q` given on the lights `support`.
fn hold_times(rows: &SampleRows, l: usize, support: &[usize], q: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(rows.hold_rows, q.ncols());
    let mut off = 0;
    let pos = positions(support, l);
    for k in rows.batches() {
        let ht = k.held_out_t(&pos, support.len());
        let h = ht.transpose();
        let part = matmul(h, q);
        out.as_mut()
            .subrows_mut(off, h.nrows())
            .copy_from(part.as_ref());
        off += h.nrows();
    }
    out
}

/// `Σ_sampled ‖t (I − V Vᵀ)‖²` for any `V` with Gram `G = VᵀV`, from the fitted and held-out
/// rows: `‖F‖² + ‖H‖² − 2 tr(Vᵀ A V) + tr(G Vᵀ A V)` with `A = FᵀF + HᵀH`. `v` (`l × N`)
/// lies on the lit lights (the rest of `A` is zero) and is restricted to them.
pub(crate) fn in_sample_loss2(
    gram: &LightGram,
    rows: &SampleRows,
    v: MatRef<'_, f64>,
    g: MatRef<'_, f64>,
) -> f64 {
    let lit = gram.support();
    let op = gram.operator();
    let v = gather_rows(v, &lit);
    let av = gram.apply(op.as_ref(), &lit, v.as_ref(), Some(rows.batches()));
    let m = matmul(v.transpose(), av.as_ref());
    let mut tr = 0.0;
    let mut trg = 0.0;
    for i in 0..m.nrows() {
        tr += m[(i, i)];
        for j in 0..m.ncols() {
            trg += g[(i, j)] * m[(j, i)];
        }
    }
    (rows.norm2_fit + rows.norm2_hold - 2.0 * tr + trg).max(0.0)
}
