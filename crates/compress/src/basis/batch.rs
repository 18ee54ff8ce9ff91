//! One fetched batch of sample rows, split in a single parallel pass into what the basis cache
//! keeps: the lights the batch reaches, its rows on them, the fitted rows scaled for the f32
//! Gram update, and every row's squared norm.

use rayon::prelude::*;

use crate::dense::F32_FLOOR;
use crate::fetch::sum_squares;
use crate::runs::{IndexRun, gather_runs};

/// The largest magnitude of each of the `l` lights over the rows (row-major).
pub(super) fn column_maxima(rows: &[f32], l: usize) -> Vec<f32> {
    rows.par_chunks(l * 64)
        .map(|chunk| {
            let mut m = vec![0.0f32; l];
            for row in chunk.chunks_exact(l) {
                for (m, &x) in m.iter_mut().zip(row) {
                    *m = m.max(x.abs());
                }
            }
            m
        })
        .reduce(
            || vec![0.0f32; l],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(b) {
                    *x = x.max(y);
                }
                a
            },
        )
}

/// One parallel pass over a batch's rows (`l` lights each): each row on the `a` lights of
/// `runs`, its squared norm over all lights, and with `scale` the fitted rows `fit_idx`
/// (ascending) on those lights scaled, entries below [`F32_FLOOR`] zero. Returns
/// `(rows on the lights, scaled fitted rows, squared norms)`.
pub(super) fn split_batch(
    rows: &[f32],
    l: usize,
    runs: &[IndexRun],
    a: usize,
    fit_idx: &[usize],
    scale: Option<f32>,
) -> (Vec<f32>, Vec<f32>, Vec<f64>) {
    let count = rows.len() / l.max(1);
    let mut data = vec![0.0f32; count * a];
    let mut fa = vec![
        0.0f32;
        if scale.is_some() {
            fit_idx.len() * a
        } else {
            0
        }
    ];
    let mut row_norm2 = vec![0.0f64; count];
    if a == 0 {
        return (data, fa, row_norm2);
    }
    let floor = F32_FLOOR as f32;
    let scale = scale.unwrap_or(1.0);
    let mut fa_rows = fa.chunks_mut(a);
    let mut next_fit = fit_idx.iter().peekable();
    let fa_of: Vec<Option<&mut [f32]>> = (0..count)
        .map(|i| {
            next_fit
                .next_if(|&&f| f == i)
                .is_some()
                .then(|| fa_rows.next())
                .flatten()
        })
        .collect();
    data.par_chunks_mut(a)
        .zip(rows.par_chunks(l))
        .zip(fa_of.into_par_iter())
        .zip(row_norm2.par_iter_mut())
        .for_each(|(((d, row), f), n2)| {
            gather_runs(row, runs, d);
            *n2 = sum_squares(row);
            if let Some(f) = f {
                for (y, &x) in f.iter_mut().zip(d.iter()) {
                    let v = x * scale;
                    *y = if v.abs() < floor { 0.0 } else { v };
                }
            }
        });
    (data, fa, row_norm2)
}
