//! Projection of transport rows onto the global basis, `X = T V_g` (docs/design.md §5.2), with the
//! exact norms the error budget needs.

use std::sync::atomic::Ordering;
use std::time::Instant;

use faer::{Accum, Mat, MatRef};

use crate::basis::GlobalBasis;
use crate::dense::{F32_FLOOR, col_slice, par};
use crate::fetch::{fetch_timed, sum_squares};
use crate::global_loss::loss2_of;
use crate::report::StageTimers;
use crate::row_cache::CachedRows;
use crate::runs::{index_runs, lit_runs, runs_of};
use crate::tile::{ProjectedRows, ProjectedTile, Rect, SupportRows, active_in};
use crate::{CompressError, TransportSource};

/// Rows fetched and projected per source call: bounds the f32/f64 buffers of one tile. Each
/// chunk's product packs the basis rows it meets again, so larger chunks pay less packing per
/// flop, for a few more flops where a chunk's lit runs (the union over its rows) widen
/// (`stages` bench, `projection`).
pub(crate) const CHUNK: usize = 512;

/// The f32 route of the projection: the support rows of the stored basis in f32 (exactly its
/// values), entries below [`F32_FLOOR`] set to zero so that with rows scaled to a largest entry
/// in `[½, 1)` every product is a normal f32.
///
/// `X̃ = T V_g` through f32 products runs at twice the f64 rate, but its rounding (~10⁻⁶ of
/// each entry) would leave the global loss `‖T‖² − 2‖X‖² + Σ x G xᵀ` of a tile wrong by ~10⁻⁵
/// of itself. So on this route no error is computed from `X̃`: each leaf's error is computed
/// from the rows (`Leaf::exact`), exactly, for the factors the model stores; `X̃` only chooses
/// the blocks and their vectors.
pub(crate) struct BasisF32 {
    v: Mat<f32>,
}

impl BasisF32 {
    /// The f32 image of `basis` on its support.
    pub(crate) fn new(basis: &GlobalBasis) -> BasisF32 {
        let v = basis.v_support.as_ref();
        let v = Mat::from_fn(v.nrows(), v.ncols(), |i, j| {
            let x = v[(i, j)];
            if x.abs() < F32_FLOOR { 0.0 } else { x as f32 }
        });
        BasisF32 { v }
    }
}

/// Tolerances from this up take the f32 route of the projection ([`BasisF32`]) in the streamed
/// methods. Its rounding puts noise of ~10⁻¹² of `‖T‖²` into the blocks' rows (and so a floor
/// under what their vectors can capture), 10⁻⁸ of the budget `ε² ‖T‖²` at this tolerance;
/// smaller ones (the hard cases' near-exact fits) keep the f64 route.
pub(crate) const F32_PROJECTION_MIN_TOLERANCE: f64 = 0.01;

/// Fetches and projects the rows of `pixels` in chunks; returns `(X, ‖T‖²)`.
pub(crate) fn project(
    source: &dyn TransportSource,
    pixels: &[u32],
    basis: &GlobalBasis,
    timers: &StageTimers,
) -> Result<(Mat<f64>, f64), CompressError> {
    let l = source.lights();
    let n = basis.n();
    let mut x = Mat::<f64>::zeros(pixels.len(), n);
    let mut norm2 = 0.0;
    let mut flops = 0u64;
    for (c, chunk) in pixels.chunks(CHUNK).enumerate() {
        let rows = fetch_timed(source, chunk, &timers.rows)?;
        let t1 = Instant::now();
        norm2 += sum_squares(&rows);
        // Only the lights the basis has a row for (the other columns meet zero rows of V_g),
        // and of those only the runs some row of the chunk reaches: lights below a surface's
        // horizon are zero columns, in runs (whole faces, half faces) that the product skips.
        let support = &basis.support;
        let runs = lit_runs(&rows, l, chunk.len(), support);
        let width: usize = runs.iter().map(|r| r.1 - r.0).sum();
        // Row-major, row by row: the reads go along each fetched row (a column-major copy
        // reads `rows` with a stride of `l`).
        let lit: Vec<usize> = runs
            .iter()
            .flat_map(|&(a, b)| support[a..b].iter().copied())
            .collect();
        let mut t_data = Vec::with_capacity(chunk.len() * width);
        for row in rows.chunks_exact(l).take(chunk.len()) {
            t_data.extend(lit.iter().map(|&j| row[j] as f64));
        }
        let t = MatRef::from_row_major_slice(&t_data, chunk.len(), width);
        let xc = x.as_mut().subrows_mut(c * CHUNK, chunk.len());
        add_run_products(xc, t, basis.v_support.as_ref(), &runs, 1.0);
        flops += 2 * (chunk.len() * width * n) as u64;
        StageTimers::add(&timers.projection, t1);
    }
    timers
        .projection_flops
        .fetch_add(flops, std::sync::atomic::Ordering::Relaxed);
    Ok((x, norm2))
}

/// `out += T V[runs]`: `t` holds a chunk's lit runs of columns side by side, each multiplied by
/// its rows of `v` (the support rows of the basis).
fn add_run_products<T: faer::traits::ComplexField + Copy>(
    mut out: faer::MatMut<'_, T>,
    t: MatRef<'_, T>,
    v: MatRef<'_, T>,
    runs: &[(usize, usize)],
    one: T,
) {
    let mut off = 0;
    for &(a, b) in runs {
        faer::linalg::matmul::matmul(
            out.as_mut(),
            Accum::Add,
            t.subcols(off, b - a),
            v.subrows(a, b - a),
            one,
            par(),
        );
        off += b - a;
    }
}

/// Fetches and projects one tile: in f64 with its exact global loss, or with `f32_basis` in
/// f32 keeping its rows ([`BasisF32`]).
pub(crate) fn project_tile(
    source: &CachedRows<'_>,
    rect: Rect,
    basis: &GlobalBasis,
    timers: &StageTimers,
    f32_basis: Option<&BasisF32>,
) -> Result<ProjectedTile, CompressError> {
    let pixels = active_in(source, rect);
    if let Some(b32) = f32_basis {
        let (x, rows) = project_f32(source, &pixels, basis, b32, timers)?;
        return Ok(ProjectedTile {
            rect,
            norm2: rows.norm2.iter().sum(),
            loss2: rows.est.iter().sum(),
            pixels,
            x,
            quad: Vec::new(),
            rows: Some(rows),
        });
    }
    let (x, norm2) = project(source, &pixels, basis, timers)?;
    // The exact global loss and each row's x G xᵀ (which the μ estimate's patches, also
    // projected, do not need).
    let t0 = Instant::now();
    let quad = basis.gram.quad_rows(x.as_ref());
    let loss2 = loss2_of(norm2, x.as_ref(), quad.iter().sum());
    StageTimers::add(&timers.projection, t0);
    let n = basis.n() as u64;
    timers
        .projection_flops
        .fetch_add(2 * pixels.len() as u64 * n * n, Ordering::Relaxed);
    Ok(ProjectedTile {
        rect,
        pixels,
        x: ProjectedRows::ColumnMajor(x),
        norm2,
        loss2,
        quad,
        rows: None,
    })
}

/// The f32 route of [`project`]: `X̃ = T V_g` by f32 products on each chunk's rows scaled by a
/// power of two, the rows kept on the basis support ([`SupportRows`]).
fn project_f32(
    source: &CachedRows<'_>,
    pixels: &[u32],
    basis: &GlobalBasis,
    b32: &BasisF32,
    timers: &StageTimers,
) -> Result<(ProjectedRows, SupportRows), CompressError> {
    let n = basis.n();
    let support = &basis.support;
    let s = support.len();
    // Row-major (`ProjectedRows::RowMajor`).
    let mut x = vec![0.0f64; pixels.len() * n];
    let mut x_max = Vec::with_capacity(pixels.len());
    let mut x_norm2 = Vec::with_capacity(pixels.len());
    let mut kept = SupportRows {
        t: Vec::with_capacity(pixels.len() * s),
        s,
        norm2: Vec::with_capacity(pixels.len()),
        est: Vec::with_capacity(pixels.len()),
    };
    let mut flops = 0u64;
    let support_runs = index_runs(support);
    for (c, chunk) in pixels.chunks(CHUNK).enumerate() {
        let t1 = Instant::now();
        let at = kept.t.len();
        kept.t.resize(at + chunk.len() * s, 0.0);
        let fetching =
            source.rows_on_support(chunk, &support_runs, &mut kept.t[at..], &mut kept.norm2)?;
        timers
            .rows
            .fetch_add(fetching.as_nanos() as u64, Ordering::Relaxed);
        let t = &kept.t[at..];
        // The chunk's largest magnitude and the lights some row reaches, in lanes the
        // compiler vectorises (one running maximum waits on each comparison's latency).
        let mut lanes = [0.0f32; 16];
        let mut reached = vec![0u8; s];
        for row in t.chunks_exact(s) {
            for (a, &v) in reached.iter_mut().zip(row) {
                *a |= u8::from(v != 0.0);
            }
            let mut parts = row.chunks_exact(16);
            for part in &mut parts {
                for (m, &v) in lanes.iter_mut().zip(part) {
                    *m = m.max(v.abs());
                }
            }
            for (m, &v) in lanes.iter_mut().zip(parts.remainder()) {
                *m = m.max(v.abs());
            }
        }
        let big = lanes.iter().fold(0.0f32, |m, &v| m.max(v));
        let any: Vec<bool> = reached.iter().map(|&a| a != 0).collect();
        let runs = runs_of(&any);
        let width: usize = runs.iter().map(|r| r.1 - r.0).sum();
        // The lit runs side by side, scaled to a largest entry in [½, 1) (see `BasisF32`).
        let exponent = if big > 0.0 {
            (big.log2().floor() as i32 + 1).clamp(-100, 100)
        } else {
            0
        };
        let scale = 2f32.powi(-exponent);
        let floor = F32_FLOOR as f32;
        let mut t_data = vec![0.0f32; chunk.len() * width];
        // (`max(1)`: a chunk that reaches no light has no runs and an empty `t_data`.)
        for (row, out) in t.chunks_exact(s).zip(t_data.chunks_exact_mut(width.max(1))) {
            let mut off = 0;
            for &(a, b) in &runs {
                for (o, &v) in out[off..off + b - a].iter_mut().zip(&row[a..b]) {
                    let v = v * scale;
                    *o = if v.abs() < floor { 0.0 } else { v };
                }
                off += b - a;
            }
        }
        let tm = MatRef::from_row_major_slice(&t_data, chunk.len(), width);
        // The chunk's rows of `X̃` as the columns of `x32` (`N × rows`), i.e. row-major.
        let mut x32 = Mat::<f32>::zeros(n, chunk.len());
        add_run_products(
            x32.as_mut().transpose_mut(),
            tm,
            b32.v.as_ref(),
            &runs,
            1.0f32,
        );
        let unscale = 2f64.powi(exponent);
        let xc = &mut x[c * CHUNK * n..(c * CHUNK + chunk.len()) * n];
        let first = kept.est.len();
        for (to, i) in xc.chunks_exact_mut(n).zip(0..) {
            let (mut q, mut m) = (0.0f64, 0.0f64);
            for (d, &v) in to.iter_mut().zip(col_slice(x32.col(i))) {
                let v = v as f64 * unscale;
                *d = v;
                q += v * v;
                m = m.max(v.abs());
            }
            kept.est.push(kept.norm2[first + i] - q);
            x_max.push(m);
            x_norm2.push(q);
        }
        flops += 2 * (chunk.len() * width * n) as u64;
        let own = t1.elapsed().saturating_sub(fetching);
        timers
            .projection
            .fetch_add(own.as_nanos() as u64, Ordering::Relaxed);
    }
    timers.projection_flops.fetch_add(flops, Ordering::Relaxed);
    let x = ProjectedRows::RowMajor {
        data: x,
        n,
        max: x_max,
        norm2: x_norm2,
    };
    Ok((x, kept))
}
