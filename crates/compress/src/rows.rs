//! Fetching transport rows tile by tile and projecting them onto the global basis:
//! `X = T_tile V_g` (DESIGN §5.2), with the exact norms the error budget needs.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use faer::{Accum, Mat, MatRef};

use crate::basis::{BasisGram, CachedRows, GlobalBasis};
use crate::linalg::{col_slice, par};
use crate::{CompressError, TransportSource};

/// Rows fetched and projected per source call: bounds the f32/f64 buffers of one tile (12.6 MB
/// of fetched rows and 14.7 MB of their lit columns in f64 on the default scene). Each chunk's
/// product packs the basis rows it meets again (up to 21 MB of `V_g`), so 512 rows pay half the
/// packing per flop that 256 did: the default bake's projection products took 3–4 % less
/// thread time in two alternating pairs, for 0.5 % more flops (a chunk's lit runs are the union
/// over more rows).
const CHUNK: usize = 512;

/// An axis-aligned pixel rectangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub(crate) struct Rect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

impl Rect {
    pub(crate) fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x0 + self.w && y >= self.y0 && y < self.y0 + self.h
    }
}

/// Fetches the rows of `pixels` and rejects non-finite entries.
pub(crate) fn fetch_rows(
    source: &dyn TransportSource,
    pixels: &[u32],
) -> Result<Vec<f32>, CompressError> {
    let mut out = Vec::new();
    fetch_rows_into(source, pixels, &mut out)?;
    Ok(out)
}

/// [`fetch_rows`] into `out`, resized to the rows and zeroed first (a source need not write
/// the entries of a row it leaves at zero): a buffer reused from batch to batch is mapped
/// once, where a fresh one per batch is faulted in page by page again (the global basis's
/// 2048-row batches of the default scene are 50 MB each, 800 MB of page faults in all).
pub(crate) fn fetch_rows_into(
    source: &dyn TransportSource,
    pixels: &[u32],
    out: &mut Vec<f32>,
) -> Result<(), CompressError> {
    let l = source.lights();
    let len = pixels.len() * l;
    if out.capacity() < len {
        // Fresh zeroed pages, faulted in by the source's (parallel) writes.
        *out = vec![0.0f32; len];
    } else {
        out.clear();
        out.resize(len, 0.0);
    }
    if pixels.is_empty() {
        return Ok(());
    }
    source
        .rows(pixels, out.as_mut_slice())
        .map_err(|e| CompressError::Source {
            pixel: pixels[0],
            source: e,
        })?;
    // A check without an early exit per element (which the compiler can vectorise), then the
    // position only where it failed.
    let finite = out
        .chunks(4096)
        .all(|c| !c.iter().fold(false, |bad, &x| bad | !x.is_finite()));
    if !finite && let Some(pos) = out.iter().position(|v| !v.is_finite()) {
        return Err(CompressError::NonFinite {
            pixel: pixels[pos / l],
            light: pos % l,
            value: out[pos],
        });
    }
    Ok(())
}

/// Thread-summed stage timers (nanoseconds).
#[derive(Default)]
pub(crate) struct Timers {
    pub rows: AtomicU64,
    pub projection: AtomicU64,
    pub blocks: AtomicU64,
    /// Flops of the projections (not a time).
    pub projection_flops: AtomicU64,
}

impl Timers {
    pub(crate) fn add(counter: &AtomicU64, since: Instant) {
        counter.fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }

    pub(crate) fn secs(counter: &AtomicU64) -> f64 {
        counter.load(Ordering::Relaxed) as f64 * 1e-9
    }
}

/// One tile's active pixels and their projected rows.
pub(crate) struct TileData {
    /// The tile.
    pub rect: Rect,
    /// Active pixels in raster order within the tile.
    pub pixels: Vec<u32>,
    /// `X = T V_g`, one row per pixel.
    pub x: TileX,
    /// `‖T_tile‖²_F`.
    pub norm2: f64,
    /// `‖T_tile − X V_gᵀ‖²_F`, exact for the stored (rounded) basis.
    pub loss2: f64,
    /// `x G xᵀ` of every row ([`BasisGram::quad_rows`]): what its block can recover at most
    /// is `2‖x‖² − x G xᵀ`. Empty on the f32 route ([`TileData::rows`]).
    pub quad: Vec<f64>,
    /// The fetched rows, kept where `x` came from f32 products ([`project_tile`] with a
    /// [`Basis32`]): a leaf's errors are then computed from them ([`crate::leaf::Leaf::exact`]).
    pub rows: Option<TileRows>,
}

/// A tile's `X = T V_g` (`p × N`), in the layout its route writes and its readers want.
pub(crate) enum TileX {
    /// Column-major: the f64 route, which the clustered methods concatenate.
    Columns(Mat<f64>),
    /// Row-major (`p · N` entries, each pixel's row contiguous): the f32 route, whose reader
    /// is the blocks' gather of their rows (`tree::PixelRows`), with each row's largest
    /// magnitude and squared norm (summed in column order), which the projection has at hand.
    Rows {
        data: Vec<f64>,
        n: usize,
        max: Vec<f64>,
        norm2: Vec<f64>,
    },
}

impl TileX {
    /// `X` as a matrix view, in either layout.
    pub(crate) fn view(&self) -> MatRef<'_, f64> {
        match self {
            TileX::Columns(m) => m.as_ref(),
            TileX::Rows { data, n, .. } => {
                MatRef::from_row_major_slice(data, data.len().checked_div(*n).unwrap_or(0), *n)
            }
        }
    }
}

/// A tile's fetched rows on the basis support, kept for the exact errors of its leaves where
/// its projection ran in f32.
pub(crate) struct TileRows {
    /// `p × s` row-major: each row's entries on the basis support (`s` = its length); the
    /// other lights meet zero rows of `V_g`.
    pub t: Vec<f32>,
    pub s: usize,
    /// `‖t‖²` of each whole row (every light).
    pub norm2: Vec<f64>,
    /// Each row's estimated global loss `‖t‖² − ‖x̃‖²` (`G = I`, the f32 `x̃`): only the split
    /// of the reported error into its global and block parts reads it, never its total.
    pub est: Vec<f64>,
}

/// The f32 route of the projection: the support rows of the stored basis in f32 (exactly its
/// values), entries below 2⁻⁶⁰ set to zero so that with rows scaled to a largest entry in
/// `[½, 1)` every product is a normal f32.
///
/// `X̃ = T V_g` through f32 products runs at twice the f64 rate (the default scene's projection
/// is 2.6·10¹¹ flops, at the f64 peak of this machine), but its rounding (~10⁻⁶ of each entry)
/// would leave the global loss `‖T‖² − 2‖X‖² + Σ x G xᵀ` of a tile wrong by ~10⁻⁵ of itself.
/// So on this route no error is computed from `X̃`: each leaf's error is computed from the
/// rows (`Leaf::exact`), exactly, for the factors the model stores; `X̃` only chooses the
/// blocks and their vectors.
pub(crate) struct Basis32 {
    v: Mat<f32>,
    /// Allocations of finished tiles' kept rows ([`TileRows::t`], 59 MB for a full 64² tile of
    /// the default scene) and of their `X` (24 MB), handed to the next tile
    /// ([`Basis32::recycle`]) instead of fresh ones faulted in page by page for every tile: at
    /// most one of each per tile in flight.
    spare_rows: std::sync::Mutex<Vec<Vec<f32>>>,
    spare_x: std::sync::Mutex<Vec<Vec<f64>>>,
}

impl Basis32 {
    pub(crate) fn new(basis: &GlobalBasis) -> Basis32 {
        let floor = 2f64.powi(-60);
        let v = basis.v_support.as_ref();
        let v = Mat::from_fn(v.nrows(), v.ncols(), |i, j| {
            let x = v[(i, j)];
            if x.abs() < floor { 0.0 } else { x as f32 }
        });
        Basis32 {
            v,
            spare_rows: std::sync::Mutex::new(Vec::new()),
            spare_x: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Returns a finished tile's buffers for the next tile's.
    pub(crate) fn recycle(&self, tile: TileData) {
        if let Some(rows) = tile.rows {
            lock(&self.spare_rows).push(rows.t);
        }
        if let TileX::Rows { data, .. } = tile.x {
            lock(&self.spare_x).push(data);
        }
    }

    /// An empty row buffer with room for `len` entries, reusing a recycled one.
    fn row_buffer(&self, len: usize) -> Vec<f32> {
        let reused = lock(&self.spare_rows).pop();
        let mut t = reused.unwrap_or_default();
        t.clear();
        t.reserve(len);
        t
    }

    /// `len` zeros for a tile's `X`, in a recycled buffer where there is one.
    fn x_buffer(&self, len: usize) -> Vec<f64> {
        let reused = lock(&self.spare_x).pop();
        match reused {
            Some(mut x) => {
                x.clear();
                x.resize(len, 0.0);
                x
            }
            None => vec![0.0; len],
        }
    }
}

/// The pool's lock (a pool is only a cache of allocations: one a panicking thread held is
/// still usable).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Tolerances from this up take the f32 route of the projection ([`Basis32`]) in the streamed
/// methods. Its rounding puts noise of ~10⁻¹² of `‖T‖²` into the blocks' rows (and so a floor
/// under what their vectors can capture), 10⁻⁸ of the budget `ε² ‖T‖²` at this tolerance;
/// smaller ones (the hard cases' near-exact fits) keep the f64 route.
pub(crate) const F32_PROJECTION_MIN_TOLERANCE: f64 = 0.01;

/// The tiles (row-major grid of `tile × tile` rectangles) covering the image.
pub(crate) fn tiles(width: usize, height: usize, tile: usize) -> Vec<Rect> {
    let mut out = Vec::new();
    for y0 in (0..height).step_by(tile) {
        for x0 in (0..width).step_by(tile) {
            out.push(Rect {
                x0: x0 as u32,
                y0: y0 as u32,
                w: tile.min(width - x0) as u32,
                h: tile.min(height - y0) as u32,
            });
        }
    }
    out
}

/// Active pixels of `rect` in raster order.
pub(crate) fn active_in(source: &dyn TransportSource, rect: Rect) -> Vec<u32> {
    let width = source.width() as u32;
    let mut out = Vec::new();
    for y in rect.y0..rect.y0 + rect.h {
        for x in rect.x0..rect.x0 + rect.w {
            let p = y * width + x;
            if source.active(p as usize) {
                out.push(p);
            }
        }
    }
    out
}

/// Fetches and projects the rows of `pixels` in chunks; returns `(X, ‖T‖²)`.
pub(crate) fn project(
    source: &dyn TransportSource,
    pixels: &[u32],
    basis: &GlobalBasis,
    timers: &Timers,
) -> Result<(Mat<f64>, f64), CompressError> {
    let l = source.lights();
    let n = basis.n();
    let mut x = Mat::<f64>::zeros(pixels.len(), n);
    let mut norm2 = 0.0;
    let mut flops = 0u64;
    for (c, chunk) in pixels.chunks(CHUNK).enumerate() {
        let rows = fetch_timed(source, chunk, timers)?;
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
        Timers::add(&timers.projection, t1);
    }
    timers
        .projection_flops
        .fetch_add(flops, std::sync::atomic::Ordering::Relaxed);
    Ok((x, norm2))
}

/// [`fetch_rows`] under the rows timer.
fn fetch_timed(
    source: &dyn TransportSource,
    pixels: &[u32],
    timers: &Timers,
) -> Result<Vec<f32>, CompressError> {
    let t0 = Instant::now();
    let rows = fetch_rows(source, pixels)?;
    Timers::add(&timers.rows, t0);
    Ok(rows)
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

/// `Σ x²` in f64, in eight interleaved partial sums (one add chain per lane, which the compiler
/// vectorises; a single running sum waits on each add's latency), added in a fixed order.
pub(crate) fn sum_squares(x: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v as f64 * v as f64;
        }
    }
    let tail: f64 = chunks
        .remainder()
        .iter()
        .map(|&v| v as f64 * v as f64)
        .sum();
    acc.iter().sum::<f64>() + tail
}

/// A run of consecutive indices in an ascending index list: `idx[at..at + len]` is
/// `from..from + len`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct IndexRun {
    pub from: usize,
    pub at: usize,
    pub len: usize,
}

/// The maximal runs of consecutive values in the ascending `idx`. The lights a batch of rows
/// or the basis reaches are whole stretches of cube texels (the default scene's 3591 lit
/// lights are 7 runs, each 2048-row batch's 5 to 8), so a gather or scatter by runs is a few
/// slice copies per row instead of an indexed load or store per entry.
pub(crate) fn index_runs(idx: &[usize]) -> Vec<IndexRun> {
    let mut runs: Vec<IndexRun> = Vec::new();
    for (at, &j) in idx.iter().enumerate() {
        match runs.last_mut() {
            Some(r) if r.from + r.len == j => r.len += 1,
            _ => runs.push(IndexRun {
                from: j,
                at,
                len: 1,
            }),
        }
    }
    runs
}

/// `out[k] = row[idx[k]]` for the index list whose runs are `runs` (`out` as long as it).
pub(crate) fn gather_runs(row: &[f32], runs: &[IndexRun], out: &mut [f32]) {
    for r in runs {
        out[r.at..r.at + r.len].copy_from_slice(&row[r.from..r.from + r.len]);
    }
}

/// `row[idx[k]] = vals[k]` for the index list whose runs are `runs`, every other entry of
/// `row` zero.
pub(crate) fn scatter_runs(vals: &[f32], runs: &[IndexRun], row: &mut [f32]) {
    let mut end = 0;
    for r in runs {
        row[end..r.from].fill(0.0);
        row[r.from..r.from + r.len].copy_from_slice(&vals[r.at..r.at + r.len]);
        end = r.from + r.len;
    }
    row[end..].fill(0.0);
}

/// Zero columns shorter than this between lit ones are multiplied rather than skipped (a
/// product per run has its own overhead).
const RUN_GAP: usize = 16;

/// The runs `[a, b)` of positions in `support` where some of the `count` rows (`l` entries
/// each) is non-zero, with gaps shorter than [`RUN_GAP`] closed. On the default scene (256²,
/// R = 32) a chunk of 256 rows had 5.7 runs on average covering 87 % of the support.
fn lit_runs(rows: &[f32], l: usize, count: usize, support: &[usize]) -> Vec<(usize, usize)> {
    let mut any = vec![false; support.len()];
    for row in rows.chunks_exact(l).take(count) {
        for (a, &j) in any.iter_mut().zip(support) {
            *a |= row[j] != 0.0;
        }
    }
    runs_of(&any)
}

/// The runs `[a, b)` of `true` in `any`, with gaps shorter than [`RUN_GAP`] closed.
fn runs_of(any: &[bool]) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (k, _) in any.iter().enumerate().filter(|(_, a)| **a) {
        match runs.last_mut() {
            Some(r) if k - r.1 < RUN_GAP => r.1 = k + 1,
            _ => runs.push((k, k + 1)),
        }
    }
    runs
}

/// `‖T − X Vᵀ‖² = ‖T‖² − 2‖X‖² + Σ x G xᵀ` for `X = T V` and `G = VᵀV` (exact for any `V`).
pub(crate) fn global_loss2(norm2: f64, x: MatRef<'_, f64>, gram: &BasisGram) -> f64 {
    loss2_of(norm2, x, gram.quad_sum(x))
}

/// [`global_loss2`] with `Σ x G xᵀ` given.
fn loss2_of(norm2: f64, x: MatRef<'_, f64>, quad: f64) -> f64 {
    (norm2 - 2.0 * x.squared_norm_l2() + quad).max(0.0)
}

/// Fetches and projects one tile: in f64 with its exact global loss, or with `fast` in f32
/// keeping its rows ([`Basis32`]).
pub(crate) fn project_tile(
    source: &CachedRows<'_>,
    rect: Rect,
    basis: &GlobalBasis,
    timers: &Timers,
    fast: Option<&Basis32>,
) -> Result<TileData, CompressError> {
    let pixels = active_in(source, rect);
    if let Some(b32) = fast {
        let (x, rows) = project32(source, &pixels, basis, b32, timers)?;
        return Ok(TileData {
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
    Timers::add(&timers.projection, t0);
    let n = basis.n() as u64;
    timers
        .projection_flops
        .fetch_add(2 * pixels.len() as u64 * n * n, Ordering::Relaxed);
    Ok(TileData {
        rect,
        pixels,
        x: TileX::Columns(x),
        norm2,
        loss2,
        quad,
        rows: None,
    })
}

/// The f32 route of [`project`]: `X̃ = T V_g` by f32 products on each chunk's rows scaled by a
/// power of two, the rows kept on the basis support ([`TileRows`]).
pub(crate) fn project32(
    source: &CachedRows<'_>,
    pixels: &[u32],
    basis: &GlobalBasis,
    b32: &Basis32,
    timers: &Timers,
) -> Result<(TileX, TileRows), CompressError> {
    let n = basis.n();
    let support = &basis.support;
    let s = support.len();
    // Row-major (`TileX::Rows`).
    let mut x = b32.x_buffer(pixels.len() * n);
    let mut x_max = Vec::with_capacity(pixels.len());
    let mut x_norm2 = Vec::with_capacity(pixels.len());
    let mut kept = TileRows {
        t: b32.row_buffer(pixels.len() * s),
        s,
        norm2: Vec::with_capacity(pixels.len()),
        est: Vec::with_capacity(pixels.len()),
    };
    let mut flops = 0u64;
    let support_runs = index_runs(support);
    let mut buf = Vec::new();
    for (c, chunk) in pixels.chunks(CHUNK).enumerate() {
        let t1 = Instant::now();
        let at = kept.t.len();
        kept.t.resize(at + chunk.len() * s, 0.0);
        let fetching = source.rows_on_support(
            chunk,
            &support_runs,
            &mut kept.t[at..],
            &mut kept.norm2,
            &mut buf,
        )?;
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
        // The lit runs side by side, scaled to a largest entry in [½, 1) (see `Basis32`).
        let exponent = if big > 0.0 {
            (big.log2().floor() as i32 + 1).clamp(-100, 100)
        } else {
            0
        };
        let scale = 2f32.powi(-exponent);
        let floor = 2f32.powi(-60);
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
    let x = TileX::Rows {
        data: x,
        n,
        max: x_max,
        norm2: x_norm2,
    };
    Ok((x, kept))
}
