//! The sample's estimate of the global loss `‖T (I − V_g V_gᵀ)‖²`: on the rows held out of
//! the fit (unbiased), or in-sample (optimistic, exact when every row is sampled).

use faer::{Mat, MatRef};

use crate::basis::gram::{LightGram, positions};
use crate::basis::sample::SampleRows;
use crate::dense::{gather_rows, map_columns, matmul, matmul32, scale_of, to_f32_floored};
use crate::global_loss::{BasisGram, global_loss2};

/// The held-out loss estimate `‖H‖² − 2‖H V‖² + Σ x G xᵀ` is taken from f32 products
/// ([`hold_times_f32`]) where it is at least this fraction of `‖H‖²`, and recomputed in f64
/// below it. Its cancellation loses about `2 ⟨E, H V⟩` for the products' rounding `E`: at most
/// `2 ‖E‖ ‖H V‖ ≲ 10⁻⁵ ‖H‖²` (Cauchy–Schwarz, with `E` a few 10⁻⁶ of `H V`), 5 % of an
/// estimate at this floor, where the sample's own error is 10–30 %. Near-exact fits (low-rank
/// rows, a tiny tolerance) fall under it and keep the f64 products, whose estimate resolves
/// losses down to ~10⁻¹⁵ of `‖H‖²`.
const HOLD_F32_MIN_LOSS: f64 = 2e-4;

/// `Σ_held-out ‖h (I − V Vᵀ)‖²` for the basis `v_support` on the lights `support` (ascending)
/// of `l`, with Gram `gram`.
pub(crate) fn held_out_loss2(
    rows: &SampleRows,
    l: usize,
    support: &[usize],
    v_support: MatRef<'_, f64>,
    gram: &BasisGram,
) -> f64 {
    let loss2_of = |x: Mat<f64>| global_loss2(rows.norm2_hold, x.as_ref(), gram);
    let loss2 = loss2_of(hold_times_f32(rows, l, support, v_support));
    if loss2 < HOLD_F32_MIN_LOSS * rows.norm2_hold {
        loss2_of(hold_times(rows, l, support, v_support))
    } else {
        loss2
    }
}

/// `H Q` over the held-out rows (`h × b`), for `q` given on the lights `support`.
pub(crate) fn hold_times(
    rows: &SampleRows,
    l: usize,
    support: &[usize],
    q: MatRef<'_, f64>,
) -> Mat<f64> {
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

/// [`hold_times`] through f32 products (twice the f64 rate; the held-out rows are f32 as
/// traced and `q` is a basis rounded to f32), each summed in f32 over the support: good to a
/// few 10⁻⁶ of `|H| |Q|`, which is all a loss estimate needs (see [`HOLD_F32_MIN_LOSS`]). Each
/// batch of rows and `q` are scaled by powers of two so that no product is subnormal.
pub(crate) fn hold_times_f32(
    rows: &SampleRows,
    l: usize,
    support: &[usize],
    q: MatRef<'_, f64>,
) -> Mat<f64> {
    let (q_exp, q_scale) = scale_of(q.norm_max());
    let q32 = to_f32_floored(q, |_| q_scale);
    let mut out = Mat::<f64>::zeros(rows.hold_rows, q.ncols());
    let mut off = 0;
    let pos = positions(support, l);
    for k in rows.batches() {
        let (ht, h_exp) = k.held_out_t32(&pos, support.len());
        let part = matmul32(ht.as_ref().transpose(), q32.as_ref());
        let unscale = 2f64.powi(h_exp + q_exp);
        let part = map_columns(part.as_ref(), part.nrows(), false, |_, src, to| {
            for (d, &v) in to.iter_mut().zip(src) {
                *d = v as f64 * unscale;
            }
        });
        out.as_mut()
            .subrows_mut(off, part.nrows())
            .copy_from(part.as_ref());
        off += part.nrows();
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
