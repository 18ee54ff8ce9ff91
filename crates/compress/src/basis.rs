//! The global light basis `V_g` (DESIGN §5.1, paper §4.1 and §5.1): the leading right singular
//! vectors of a stratified random sample of transport rows.
//!
//! **Cache.** A [`BasisCache`] lives for one [`crate::compress`] call. It keeps the nested
//! stratified sample, the light Gram matrix `FᵀF` of the fitted rows (or the rows themselves
//! when `l` is too large for an `l × l` matrix), every sampled row as f32 and the last Ritz
//! basis, so that growing the sample (the stability loop below, or a retry of `compress`) only
//! fetches and adds the new rows: nothing is recomputed from scratch. The pass over the tiles
//! reads the sampled rows from the cache ([`CachedRows`]) instead of tracing them again: on
//! the default scene (256², R = 32) the sample is 32 768 of the 43 235 rows.
//!
//! **Lit lights.** Lights that no sampled row reaches (below the floor: 2557 of the default
//! scene's 6144) are zero columns of every sampled row, so the operator is zero on them and
//! its eigenvectors there too. The Gram update, the eigen problem and the projection run on
//! the lit lights alone, exactly, and `V_g` gets zero rows elsewhere: on the default scene
//! that cuts the Gram flops 3.5× (0.99 → 0.29 TFLOP), the subspace iteration's 2.4× (1.24 →
//! 0.52 TFLOP, then 0.43 with the Cholesky QR below) and the projection's 1.6×.
//!
//! **Route.** Only the leading `N ≪ l` eigenvectors of `FᵀF` are needed, so there is no dense
//! `l × l` eigen decomposition (≈ 9 l³ flops, 2·10¹² at l = 6144): a randomized block subspace
//! iteration ([`ritz`]) with a few power steps and a Rayleigh–Ritz step costs
//! `(q + 1) · 2 l² b` flops for `b ≈ 1.25 N` columns (`q · 2 l² b` where a Nyström step on the
//! last power step's product replaces the Rayleigh–Ritz one, [`nystrom_block`]; the default
//! route), warm-started from the previous sample's
//! basis; its bases are orthonormalised by Cholesky QR ([`chol_qr`]), Householder where that is
//! unstable. The operator is the explicit light Gram while `l ≤` [`LIGHT_GRAM_MAX`]: it is built
//! incrementally in `l²/2` flops per row (linear in the sample, so a doubling only pays for its
//! new rows), and once the sample has more rows than `l / 2` one product with it is cheaper than
//! going through the rows twice (`2 l² b` against `4 s l b`). The Gram's products run in f32
//! over up to 2048 rows at a time, summed in f64 ([`add_gram_f32`]: twice the f64 rate; the rows
//! are f32 as traced, and non-negative, so each partial sum is good to a few 10⁻⁶ of its entry);
//! the power steps run in f32, the Rayleigh–Ritz product in f64 or, where those steps are all
//! f32, none (the Nyström step; see [`F32_LAST_STEP_MIN_BUDGET`]), and the small eigen problem
//! in f64. Above that size (`l²` f64
//! would pass 512 MiB) the rows are kept and applied as `Fᵀ (F Q)`.
//!
//! **N.** `N` keeps the fraction `energy` of the fitted rows' energy (paper §5.1: "the number
//! of eigenvectors needed to capture most of the total energy"). Under the default energy every
//! [`HOLD`]-th sampled row is held out of the fit, and the global loss of the basis is estimated
//! on those rows (unbiased, where the in-sample loss is optimistic); when that estimate leaves
//! the blocks too little of the budget, `compress` retries with a twice larger sample, which
//! this cache extends. Choosing `N` on the held-out rows instead (the smallest `N` whose
//! held-out loss is half the budget) was tried and is not used: at the sample sizes one can
//! afford it is far too large on real scenes (the default scene at 256², R = 32: N = 2467 from
//! 8192 rows against 698 in-sample from 16384, and three times the cost per pixel), because a
//! basis fitted to a few thousand rows generalises slowly.

use std::collections::HashMap;
use std::time::Instant;

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef, Side};
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::Serialize;

use crate::linalg::{col_slice, col_slice_mut, gather_rows, map_columns, matmul, par};
use crate::rows::{
    IndexRun, fetch_rows, fetch_rows_into, gather_runs, index_runs, scatter_runs, sum_squares,
};

use crate::{CompressError, TransportSource};

/// The global basis and what the sample says about the error budget.
pub(crate) struct GlobalBasis {
    /// `l × N`, f32-representable values (the ones the model stores), orthonormal columns.
    pub v: Mat<f64>,
    /// `VᵀV` of the rounded basis (`N × N`), for the exact global loss.
    pub gram: BasisGram,
    /// Sampled pixels.
    pub sample: Vec<u32>,
    /// `(P / s) Σ_sample ‖t‖²`: the estimate of `‖T‖²_F`.
    pub norm2_est: f64,
    /// The global loss estimate: on the held-out rows, or in-sample (optimistic); NaN where
    /// [`global_basis`] was told the basis does not need one.
    pub loss2_est: f64,
    /// `[sample rows, N]` for every sample size evaluated (0: no N met the target).
    pub n_by_sample: Vec<[usize; 2]>,
    /// Whether N was chosen on held-out rows.
    pub held_out: bool,
    /// The lights whose row of `v` is not zero (ascending), and `v` restricted to them
    /// (`support.len() × N`): `T V = T[:, support] V[support, :]` exactly. Lights no sampled
    /// row reaches (below the floor of the default scene: 2557 of 6144) get zero rows in `v`.
    pub support: Vec<usize>,
    pub v_support: Mat<f64>,
}

impl GlobalBasis {
    /// The lights with a non-zero row in `v` and `v` restricted to them.
    pub(crate) fn support_of(v: MatRef<'_, f64>) -> (Vec<usize>, Mat<f64>) {
        let support: Vec<usize> = (0..v.nrows())
            .filter(|&i| (0..v.ncols()).any(|j| v[(i, j)] != 0.0))
            .collect();
        let v_support = gather_rows(v, &support);
        (support, v_support)
    }

    pub(crate) fn n(&self) -> usize {
        self.v.ncols()
    }

    /// Row-major f32 copy for the model (`basis[j·N + k]`).
    pub(crate) fn to_f32(&self) -> Vec<f32> {
        crate::linalg::to_f32_rows(self.v.as_ref(), self.n())
    }
}

/// Wall seconds inside the global basis, summed over the calls of one compression.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BasisSeconds {
    /// Fetching the sampled rows from the source (the bake of the sample).
    pub rows: f64,
    /// Adding the rows to the light Gram matrix.
    pub gram: f64,
    /// Subspace iterations and Rayleigh–Ritz steps.
    pub eigen: f64,
    /// Projecting the held-out rows and choosing N.
    pub choose: f64,
}

/// Floating-point operations counted inside the global basis (a multiply-add is two), summed
/// over the calls of one compression: with [`BasisSeconds`], the achieved rate.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BasisFlops {
    /// Adding rows to the light Gram matrix (`l²` per row: its lower triangle).
    pub gram: f64,
    /// Subspace iterations and Rayleigh–Ritz steps: the operator products, the QR
    /// factorisations and the small projections.
    pub eigen: f64,
}

/// One sampled row in `HOLD` is held out of the fit to estimate the global loss.
pub(crate) const HOLD: usize = 5;

/// Bytes of sampled rows the cache keeps for the tile pass (f32, on the lights each batch
/// reaches; the default scene at 256², R = 32 keeps 470 MB). Past it only the held-out rows are
/// kept, and the tile pass traces the other sampled rows again.
pub const ROW_CACHE_MAX_BYTES: usize = 2 << 30;

/// Largest light count whose `l × l` Gram matrix is kept (f64: 512 MiB at 8192).
pub const LIGHT_GRAM_MAX: usize = 8192;

/// Rows fetched per source call while sampling: also the inner dimension of each Gram
/// update, which runs at 73 GFLOP/s from 2048 rows on against 63 from 1024 (default scene).
const BATCH: usize = 2048;

/// Power steps of a cold / warm-started subspace iteration. Two warm steps with `b ≈ 1.25 N`
/// columns find as good a basis as one step with twice the columns (the same N on the default
/// scene) for two thirds of the products. The steps' products run in f32, the Rayleigh–Ritz
/// one in f64, or under the default tolerance none (the Nyström step, see
/// [`F32_LAST_STEP_MIN_BUDGET`]); with the Rayleigh–Ritz one in f32 too, the directions
/// whose eigenvalues are below ~1e-7 of the largest are lost in rounding and the basis needs
/// more vectors (tried: the 4096-row attempt no longer met the energy with 819 columns).
const ITERS_COLD: usize = 2;
const ITERS_WARM: usize = 2;

/// The largest sample a subspace iteration starts cold on (see [`global_basis`]).
pub(crate) const COLD_SAMPLE: usize = 4096;

/// Expected growth of N per doubling of the sample before two attempts have measured it (the
/// default scene at 256², R = 32: N = 455 → 606 → 696 from 4096 to 16384 rows), and the
/// least growth per doubling assumed after.
const WARM_GROWTH: f64 = 1.35;
const WARM_GROWTH_MIN: f64 = 1.1;

/// The fitted rows, as their light Gram or as the rows themselves.
enum Fit {
    /// Lower triangle of `FᵀF` on the lit lights (in the order of [`BasisCache::support`]),
    /// accumulated in f64: the other rows and columns of `FᵀF` are zero.
    Gram(Mat<f64>),
    /// Batches of fitted rows (`rows × l` each).
    Rows(Vec<Mat<f64>>),
}

/// One batch of sampled rows, kept as f32 on the lights the batch reaches: the held-out rows
/// for the loss estimate, and every row for the pass over the tiles ([`CachedRows`]), which
/// then does not trace them again.
struct Kept {
    /// The lights with a non-zero entry in some row of the batch, ascending.
    cols: Vec<usize>,
    /// `cols` as runs of consecutive lights.
    runs: Vec<IndexRun>,
    /// `rows × cols.len()`, row-major.
    data: Vec<f32>,
    /// The rows of the batch that are held out.
    hold: Vec<usize>,
}

/// One stratum `[lo, hi)` of the active pixels with the index of its sampled pixel.
#[derive(Clone, Copy)]
struct Cell {
    lo: usize,
    hi: usize,
    chosen: usize,
}

/// What one compression keeps of its global-basis sample across sample growths and retries.
pub(crate) struct BasisCache {
    active: Vec<u32>,
    lights: usize,
    rng: Pcg64,
    cells: Vec<Cell>,
    taken: Vec<bool>,
    sample: Vec<u32>,
    fit: Fit,
    fit_rows: usize,
    /// Every sampled row, by batch, and where each sampled pixel's row is.
    kept: Vec<Kept>,
    kept_at: HashMap<u32, (u32, u32)>,
    kept_bytes: usize,
    /// [`ROW_CACHE_MAX_BYTES`] (smaller in tests).
    row_cache_max: usize,
    hold_rows: usize,
    norm2_fit: f64,
    norm2_hold: f64,
    max_abs: f32,
    /// Lights with a non-zero entry in some sampled row (fitted or held out), ascending: the
    /// operator `FᵀF (+ HᵀH)` is zero outside them, so the eigen problem is solved on them.
    lit: Vec<bool>,
    /// The last Ritz basis (warm start) and the N chosen with it.
    warm: Option<Warm>,
    history: Vec<[usize; 2]>,
    /// The f32 partial Gram of [`add_gram_f32`], kept between the batches of one growth of
    /// the sample (a fresh `a²` f32 matrix per batch, 51 MB on the default scene, was
    /// allocated, zeroed and faulted in 16 times); freed before each eigen problem, whose
    /// operator copies would otherwise sit beside it at the peak.
    gram_scratch: Vec<f32>,
    /// The last batch's fetched rows and its scaled fitted rows, whose allocations the next
    /// batch reuses (50 and 24 MB per 2048-row batch on the default scene, faulted in again
    /// for each batch when fresh); freed before each eigen problem.
    fetch_buf: Vec<f32>,
    fa_buf: Vec<f32>,
    /// Time split.
    pub seconds: BasisSeconds,
    /// Work split.
    pub flops: BasisFlops,
}

impl BasisCache {
    /// An empty cache for the active pixels of a source with `lights` lights.
    pub(crate) fn new(active: &[u32], lights: usize, seed: u64) -> BasisCache {
        let fit = if lights <= LIGHT_GRAM_MAX {
            Fit::Gram(Mat::zeros(0, 0))
        } else {
            Fit::Rows(Vec::new())
        };
        BasisCache {
            active: active.to_vec(),
            lights,
            rng: Pcg64::seed_from_u64(seed),
            cells: Vec::new(),
            taken: vec![false; active.len()],
            sample: Vec::new(),
            fit,
            fit_rows: 0,
            kept: Vec::new(),
            kept_at: HashMap::new(),
            kept_bytes: 0,
            row_cache_max: ROW_CACHE_MAX_BYTES,
            hold_rows: 0,
            norm2_fit: 0.0,
            norm2_hold: 0.0,
            max_abs: 0.0,
            lit: vec![false; lights],
            warm: None,
            history: Vec::new(),
            gram_scratch: Vec::new(),
            fetch_buf: Vec::new(),
            fa_buf: Vec::new(),
            seconds: BasisSeconds::default(),
            flops: BasisFlops::default(),
        }
    }

    /// Grows the nested stratified sample to at least `target` rows (all active rows when
    /// `target ≥ P`): the first sample has one pixel per stratum of `target` equal strata
    /// (bands of the image in raster order); each doubling splits every stratum in two and
    /// draws a pixel in the half without one, so every sample contains the smaller ones.
    fn grow_to(
        &mut self,
        source: &dyn TransportSource,
        target: usize,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(), CompressError> {
        let p = self.active.len();
        let mut new: Vec<usize> = Vec::new();
        if target >= p {
            new.extend((0..p).filter(|&i| !self.taken[i]));
        } else if self.cells.is_empty() {
            for k in 0..target {
                let lo = k * p / target;
                let hi = ((k + 1) * p / target).max(lo + 1);
                let chosen = self.rng.random_range(lo..hi);
                self.cells.push(Cell { lo, hi, chosen });
                new.push(chosen);
            }
        } else {
            while self.sample.len() + new.len() < target {
                let mut cells = Vec::with_capacity(2 * self.cells.len());
                let before = new.len();
                for c in &self.cells {
                    if c.hi - c.lo < 2 {
                        cells.push(*c);
                        continue;
                    }
                    let mid = (c.lo + c.hi) / 2;
                    let (lo_half, hi_half) = ((c.lo, mid), (mid, c.hi));
                    let (own, other) = if c.chosen < mid {
                        (lo_half, hi_half)
                    } else {
                        (hi_half, lo_half)
                    };
                    let pick = self.rng.random_range(other.0..other.1);
                    cells.push(Cell {
                        lo: own.0,
                        hi: own.1,
                        chosen: c.chosen,
                    });
                    cells.push(Cell {
                        lo: other.0,
                        hi: other.1,
                        chosen: pick,
                    });
                    new.push(pick);
                }
                cells.sort_by_key(|c| c.lo);
                self.cells = cells;
                if new.len() == before {
                    break;
                }
            }
        }
        let new: Vec<usize> = new.into_iter().filter(|&i| !self.taken[i]).collect();
        for &i in &new {
            self.taken[i] = true;
        }
        let pixels: Vec<u32> = new.iter().map(|&i| self.active[i]).collect();
        let goal = self.sample.len() + pixels.len();
        for chunk in pixels.chunks(BATCH) {
            self.add_rows(source, chunk)?;
            progress(self.sample.len(), goal);
        }
        Ok(())
    }

    /// Fetches `pixels` and adds them to the fit or the held-out rows.
    fn add_rows(
        &mut self,
        source: &dyn TransportSource,
        pixels: &[u32],
    ) -> Result<(), CompressError> {
        let l = self.lights;
        let t0 = Instant::now();
        let mut rows = std::mem::take(&mut self.fetch_buf);
        fetch_rows_into(source, pixels, &mut rows)?;
        self.seconds.rows += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let base = self.sample.len();
        let (fit_idx, hold_idx): (Vec<usize>, Vec<usize>) =
            (0..pixels.len()).partition(|i| (base + i) % HOLD != HOLD - 1);
        self.sample.extend_from_slice(pixels);
        // The lights this batch reaches (the largest |entry| of each column): the Gram update
        // is computed on them alone and scattered (exact: the other columns are zero).
        let col_max = rows
            .par_chunks(l * 64)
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
            );
        self.max_abs = col_max.iter().fold(self.max_abs, |m, &x| m.max(x));
        let cols: Vec<usize> = (0..l).filter(|&j| col_max[j] != 0.0).collect();
        let a = cols.len();
        let grows = cols.iter().any(|&j| !self.lit[j]);
        if grows {
            // New lit lights: move the Gram to the larger support (rare after the first
            // batch; the new rows and columns are zero).
            let old = self.support();
            for &j in &cols {
                self.lit[j] = true;
            }
            let support = lit_list(&self.lit);
            if let Fit::Gram(g) = &mut self.fit {
                let new = support.len();
                let pos = positions(&support, l);
                // Old entry `(io, jo)` of the lower triangle goes to `(at[io], at[jo])`.
                let at: Vec<usize> = old.iter().map(|&i| pos[i]).collect();
                grow_lower(g, &at, new, l);
            }
        }
        // The batch on its own columns in f32 for `add_gram_f32` (`fa`, the fitted rows only),
        // scaled by a power of two (exact) to a largest entry in [½, 1), with the entries below
        // 2⁻⁶⁰ of it set to zero: every product is then a normal f32 (subnormal operands run
        // tens of times slower, and glossy lobes' tails reach 10⁻³⁰), and what is dropped is
        // below 10⁻³⁶ of the batch's largest Gram entry. This only shapes the basis: the losses
        // are computed from the rows themselves.
        let gram_rows = matches!(self.fit, Fit::Gram(_)) && !fit_idx.is_empty() && a > 0;
        let batch_max = cols.iter().fold(0.0f32, |m, &j| m.max(col_max[j]));
        // (The exponent is clamped so that the scale itself stays a normal f32 even for a batch
        // whose largest entry is subnormal or near f32's maximum.)
        let exponent = (batch_max.log2().floor() as i32 + 1).clamp(-100, 100);
        let scale = 2f32.powi(-exponent);
        let floor = 2f32.powi(-60);
        // One parallel pass over the rows writes each one's lit columns, its scaled copy when it
        // is fitted and its squared norm, where three passes read the batch again (on the
        // default scene that showed no time difference: 0.44–0.46 s with the column scan,
        // beside 2.0 s of products).
        let mut data = vec![0.0f32; pixels.len() * a];
        // (Reused from batch to batch, as the fetched rows: every entry is written below.)
        let mut fa = std::mem::take(&mut self.fa_buf);
        fa.clear();
        fa.resize(if gram_rows { fit_idx.len() * a } else { 0 }, 0.0);
        let mut row_norm2 = vec![0.0f64; pixels.len()];
        let col_runs = index_runs(&cols);
        if a > 0 {
            let mut fa_rows = fa.chunks_mut(a);
            let mut next_fit = fit_idx.iter().peekable();
            let fa_of: Vec<Option<&mut [f32]>> = (0..pixels.len())
                .map(|i| {
                    (next_fit.next_if(|&&f| f == i).is_some() && gram_rows)
                        .then(|| fa_rows.next())
                        .flatten()
                })
                .collect();
            data.par_chunks_mut(a)
                .zip(rows.par_chunks(l))
                .zip(fa_of.into_par_iter())
                .zip(row_norm2.par_iter_mut())
                .for_each(|(((d, row), f), n2)| {
                    gather_runs(row, &col_runs, d);
                    *n2 = sum_squares(d);
                    if let Some(f) = f {
                        for (y, &x) in f.iter_mut().zip(d.iter()) {
                            let v = x * scale;
                            *y = if v.abs() < floor { 0.0 } else { v };
                        }
                    }
                });
        }
        // The rows' squared norms summed in row order (the same bits on any pool).
        let norm2 = |idx: &[usize]| -> f64 { idx.iter().map(|&i| row_norm2[i]).sum() };
        self.norm2_fit += norm2(&fit_idx);
        self.norm2_hold += norm2(&hold_idx);
        self.fit_rows += fit_idx.len();
        self.hold_rows += hold_idx.len();
        let lit_pos = (a != self.lit.iter().filter(|&&x| x).count())
            .then(|| positions(&lit_list(&self.lit), l));
        match &mut self.fit {
            Fit::Gram(g) if gram_rows => {
                let unscale = 1.0 / (scale as f64 * scale as f64);
                // The batch's Gram on its own `a` lights, added into the lit Gram at their
                // positions (ascending, so its lower triangle lands in the lower triangle).
                let at: Vec<usize> = match &lit_pos {
                    Some(pos) => cols.iter().map(|&j| pos[j]).collect(),
                    None => (0..a).collect(),
                };
                let fa = MatRef::from_row_major_slice(&fa, fit_idx.len(), a);
                add_gram_f32(g.as_mut(), fa, unscale, &at, &mut self.gram_scratch);
                self.flops.gram += (fit_idx.len() * a * a) as f64;
            }
            Fit::Gram(_) => {}
            Fit::Rows(batches) => batches.push(Mat::from_fn(fit_idx.len(), l, |i, j| {
                rows[fit_idx[i] * l + j] as f64
            })),
        }
        // Every row while the cache is under its cap; past it, only the held-out rows (the loss
        // estimate needs them; the fitted ones are traced again by the tile pass).
        let b = self.kept.len() as u32;
        let bytes = 4 * data.len();
        let kept = if self.kept_bytes + bytes <= self.row_cache_max {
            for (k, &p) in pixels.iter().enumerate() {
                self.kept_at.insert(p, (b, k as u32));
            }
            Kept {
                cols,
                runs: col_runs,
                data,
                hold: hold_idx,
            }
        } else {
            let mut held = Vec::with_capacity(hold_idx.len() * a);
            for (k, &i) in hold_idx.iter().enumerate() {
                held.extend_from_slice(&data[i * a..(i + 1) * a]);
                self.kept_at.insert(pixels[i], (b, k as u32));
            }
            Kept {
                cols,
                runs: col_runs,
                data: held,
                hold: (0..hold_idx.len()).collect(),
            }
        };
        self.kept_bytes += 4 * kept.data.len();
        self.kept.push(kept);
        self.fetch_buf = rows;
        self.fa_buf = fa;
        self.seconds.gram += t0.elapsed().as_secs_f64();

        Ok(())
    }

    /// Rows sampled so far.
    pub(crate) fn sample_len(&self) -> usize {
        self.sample.len()
    }

    /// The lit lights, ascending.
    fn support(&self) -> Vec<usize> {
        lit_list(&self.lit)
    }

    /// The operator on the lit lights `support` (which must be [`Self::support`]), `A[s, s]`,
    /// symmetric from the lower triangle the Gram updates accumulate; `None` when the fitted
    /// rows are kept instead.
    fn operator(&self, support: &[usize]) -> Option<Mat<f64>> {
        match &self.fit {
            Fit::Gram(g) => {
                debug_assert_eq!(g.nrows(), support.len());
                let mut op = Mat::<f64>::zeros(g.nrows(), g.nrows());
                fill_symmetric(g.as_ref(), op.as_mut(), |x| x);
                Some(op)
            }
            Fit::Rows(_) => None,
        }
    }

    /// `A[s, s] Q` for `A = FᵀF` (plus `HᵀH` when `with_hold`) on the lit lights `s`, with
    /// `q` given on them; `op` is [`Self::operator`].
    fn apply(
        &self,
        op: Option<&Mat<f64>>,
        support: &[usize],
        q: MatRef<'_, f64>,
        with_hold: bool,
    ) -> Mat<f64> {
        let mut y = match (op, &self.fit) {
            (Some(g), _) => matmul(g.as_ref(), q),
            (None, Fit::Rows(batches)) => {
                let mut y = Mat::<f64>::zeros(q.nrows(), q.ncols());
                for f in batches {
                    add_gram_product(&mut y, gather_cols(f.as_ref(), support).as_ref(), q);
                }
                y
            }
            (None, Fit::Gram(_)) => unreachable!("the Gram route always has an operator"),
        };
        if with_hold {
            let pos = positions(support, self.lights);
            for k in &self.kept {
                let ht = held_out_t(k, &pos, support.len());
                add_gram_product(&mut y, ht.transpose(), q);
            }
        }
        y
    }

    /// The row of a sampled pixel into `out` (length `l`), or `false` when it was not sampled.
    fn kept_row(&self, pixel: u32, out: &mut [f32]) -> bool {
        let Some(&(b, r)) = self.kept_at.get(&pixel) else {
            return false;
        };
        let k = &self.kept[b as usize];
        let a = k.cols.len();
        scatter_runs(&k.data[r as usize * a..(r as usize + 1) * a], &k.runs, out);
        true
    }

    /// The cached row of `pixel` on the lights of `support_runs`, written into `row` (which
    /// must be zero: only the row's lit runs are written), and its squared norm as
    /// [`sum_squares`] of the whole row; `None` when the row is not cached.
    fn kept_on_support(
        &self,
        pixel: u32,
        support_runs: &[IndexRun],
        l: usize,
        row: &mut [f32],
    ) -> Option<f64> {
        let &(b, r) = self.kept_at.get(&pixel)?;
        let k = &self.kept[b as usize];
        let a = k.cols.len();
        let vals = &k.data[r as usize * a..(r as usize + 1) * a];
        // The intersection of the batch's runs with the support's, both ascending in light.
        let (mut i, mut j) = (0, 0);
        while i < k.runs.len() && j < support_runs.len() {
            let (x, y) = (k.runs[i], support_runs[j]);
            let lo = x.from.max(y.from);
            let hi = (x.from + x.len).min(y.from + y.len);
            if lo < hi {
                row[y.at + lo - y.from..y.at + hi - y.from]
                    .copy_from_slice(&vals[x.at + lo - x.from..x.at + hi - x.from]);
            }
            if x.from + x.len <= y.from + y.len {
                i += 1;
            } else {
                j += 1;
            }
        }
        Some(sum_squares_on_runs(vals, &k.runs, l))
    }

    /// `H Q` over the held-out batches (`h × b`), for `q` given on the lit lights `support`.
    fn hold_times(&self, support: &[usize], q: MatRef<'_, f64>) -> Mat<f64> {
        let mut out = Mat::<f64>::zeros(self.hold_rows, q.ncols());
        let mut off = 0;
        let pos = positions(support, self.lights);
        for k in &self.kept {
            let ht = held_out_t(k, &pos, support.len());
            let h = ht.transpose();
            let part = matmul(h, q);
            out.as_mut()
                .subrows_mut(off, h.nrows())
                .copy_from(part.as_ref());
            off += h.nrows();
        }
        out
    }

    /// [`Self::hold_times`] through f32 products (twice the f64 rate; the held-out rows are f32
    /// as traced and `q` is a basis rounded to f32), each summed in f32 over the support: good to
    /// a few 10⁻⁶ of `|H| |Q|`, which is all a loss estimate needs (see
    /// [`HOLD_F32_MIN_LOSS`]). Each batch of rows and `q` are scaled by powers of two to a
    /// largest entry in [½, 1), with entries below 2⁻⁶⁰ set to zero, so that no product is
    /// subnormal (as in [`Op32`]).
    fn hold_times_f32(&self, support: &[usize], q: MatRef<'_, f64>) -> Mat<f64> {
        let (q_exp, q_scale) = Op32::scale_of(q.norm_max());
        let q32 = to_f32_floored(q, |_| q_scale);
        let mut out = Mat::<f64>::zeros(self.hold_rows, q.ncols());
        let mut off = 0;
        let pos = positions(support, self.lights);
        for k in &self.kept {
            let (ht, h_exp) = held_out_t32(k, &pos, support.len());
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

    /// Chooses N for the current sample; `None` when no `N` meets the held-out target. The
    /// fit is kept as the warm start ([`Warm`]), from which [`Self::basis`] forms the basis.
    fn choose(&mut self, energy: f64, cv: bool) -> Result<Option<usize>, CompressError> {
        let scratch = std::mem::take(&mut self.gram_scratch);
        // Not beside the operator copies at the eigen problem's peak.
        self.fetch_buf = Vec::new();
        self.fa_buf = Vec::new();
        let l = self.lights;
        let rows_in_op = if cv {
            self.fit_rows
        } else {
            self.fit_rows + self.hold_rows
        };
        let support = self.support();
        let a = support.len().max(1);
        // How many power steps run in f32 (see `F32_LAST_STEP_MIN_BUDGET`), on an f32 copy of
        // the operator where that is the fitted rows' Gram alone (with `cv`). Where every step
        // does, the Nyström step finishes the iteration (or, where it breaks down, a
        // Rayleigh–Ritz product in f32) and no f64 copy of the operator is made.
        let fast_steps = if 1.0 - energy >= F32_LAST_STEP_MIN_BUDGET {
            usize::MAX
        } else {
            1
        };
        let (op, op32, ritz32) = match &self.fit {
            Fit::Gram(g) if cv && fast_steps == usize::MAX => {
                (None, Some(Op32::from_lower(g.as_ref(), scratch)), true)
            }
            // Every sampled row in the operator (the sample is every active row, or nothing is
            // held out): the held-out rows' Gram is added into the f32 image once, rather than
            // applied through the rows in f64 at every step (`Self::apply` with the held-out
            // rows).
            Fit::Gram(g) if fast_steps == usize::MAX => {
                let mut o = Op32::from_lower(g.as_ref(), scratch);
                o.add_held_out(&self.kept, &positions(&support, l));
                self.flops.gram += (self.hold_rows * a * a) as f64;
                (None, Some(o), true)
            }
            _ => {
                let op = self.operator(&support);
                let op32 = op
                    .as_ref()
                    .filter(|_| cv)
                    .map(|o| Op32::from_lower(o.as_ref(), scratch));
                (op, op32, false)
            }
        };
        let cap = a.min(rows_in_op).max(1);
        // Warm start: room for N to grow with the sample (by the growth the last sizes measured),
        // since a block too small to hold the new N is thrown away and redone larger.
        let mut b = match &self.warm {
            Some(w) => {
                let n = w.n as f64 * self.n_growth();
                ((n * 1.25) as usize + 16).max(32)
            }
            None => (rows_in_op / 4).max(64),
        }
        .min(cap);
        let chosen = loop {
            let t0 = Instant::now();
            let iters = if self.warm.is_some() {
                ITERS_WARM
            } else {
                ITERS_COLD
            };
            let mut rng = Pcg64::seed_from_u64(self.rng.random());
            let warm = self.warm.as_ref().map(|w| w.start(b, &support, l));
            // `global_basis` only fits a sample with a non-zero entry, so some light is lit.
            debug_assert!(!support.is_empty());
            let RitzBlock {
                q: qa,
                u,
                lambda,
                products,
                passes,
                orthonormal,
            } = ritz(
                |q, step| match (&op32, step) {
                    (Some(o), Some(k)) if k < fast_steps => o.apply(q),
                    (Some(o), None) if ritz32 => o.apply(q),
                    _ => self.apply(op.as_ref(), &support, q, !cv),
                },
                a,
                b,
                warm.as_ref().map(|w| w.as_ref()),
                iters,
                ritz32,
                &mut rng,
            )?;
            self.seconds.eigen += t0.elapsed().as_secs_f64();
            let nystrom = products < iters + 1;
            self.flops.eigen += self.ritz_flops(a, b, cv || ritz32, products, passes, nystrom);
            let exact = b == cap;
            let accept = if exact { b } else { (b * 4 / 5).max(1) };
            let t0 = Instant::now();
            // In-sample: the fraction `energy` of the operator's rows (the fitted ones when
            // some are held out, whose loss then only estimates the budget).
            let total = if cv {
                self.norm2_fit
            } else {
                self.norm2_fit + self.norm2_hold
            };
            let n = count_for_energy(&lambda[..accept], total, energy, exact);
            self.seconds.choose += t0.elapsed().as_secs_f64();
            let warm = |n| Warm {
                q: qa,
                u,
                support: support.clone(),
                n,
                orthonormal,
            };
            match n {
                Some(n) => {
                    self.warm = Some(warm(n));
                    break Some(n);
                }
                None if !exact => {
                    // Twice as wide: each try costs a whole subspace iteration, and a cold block
                    // sized from the rows (`s / 4`) can be far short of N. Suzanne at 256², R = 32
                    // needs 1066 at 4096 rows: 819 → 1638 columns took 8.7 s of subspace
                    // iteration where 819 → 1228 → 1842 took 14.4 s, for the same N and model.
                    b = (2 * b).min(cap);
                    self.warm = Some(warm(accept));
                }
                None => {
                    self.warm = Some(warm(accept));
                    break None;
                }
            }
        };
        // The operator's buffer serves the next Gram update.
        if let Some(o) = op32 {
            self.gram_scratch = o.data;
        }
        Ok(chosen)
    }
}

impl BasisCache {
    /// Flops of one [`ritz`] call on `a` lit lights with `b` columns: its `products` operator
    /// products (`2 a² b` each through the Gram, `4 s a b` through the rows), one per power
    /// step plus the Rayleigh–Ritz one unless the Nyström step (`nystrom`) finished it, which
    /// adds about `3 b³` of `b × b` factorisations and products; its `passes` Cholesky QR
    /// passes (`2 a b²` each; a Householder fallback takes about twice that); and the
    /// Rayleigh–Ritz product `Qᵀ Z` or the Nyström step's `Q₁ᵀ Y` (`2 a b²`; the rotation `Q U`
    /// is counted where [`Self::basis`] forms it).
    fn ritz_flops(
        &self,
        a: usize,
        b: usize,
        cv: bool,
        products: usize,
        passes: usize,
        nystrom: bool,
    ) -> f64 {
        let (l, b) = (a as f64, b as f64);
        let rows = if cv {
            self.fit_rows
        } else {
            self.fit_rows + self.hold_rows
        } as f64;
        let product = match self.fit {
            Fit::Gram(_) => {
                2.0 * l * l * b
                    + if cv {
                        0.0
                    } else {
                        4.0 * self.hold_rows as f64 * l * b
                    }
            }
            Fit::Rows(_) => 4.0 * rows * l * b,
        };
        let small = if nystrom { 3.0 * b * b * b } else { 0.0 };
        products as f64 * product + passes as f64 * 2.0 * l * b * b + 2.0 * l * b * b + small
    }

    /// The first `k` Ritz vectors of the last fit (`l × k`, orthonormal): `Q U` for those
    /// columns alone, counted with the eigen problem's flops.
    fn basis(&mut self, k: usize) -> Option<Mat<f64>> {
        let w = self.warm.as_ref()?;
        let k = k.min(w.q.ncols());
        self.flops.eigen += 2.0 * (w.q.nrows() * w.q.ncols() * k) as f64;
        let t0 = Instant::now();
        let mut v = w.vectors(k);
        if !w.orthonormal && k > 0 {
            // One Cholesky QR pass on the N columns: from within NYSTROM_ORTH_MAX of
            // orthonormal to rounding.
            v = chol_qr(v.as_ref(), 1).unwrap_or_else(|| householder_q(v.as_ref()));
            self.flops.eigen += 2.0 * (w.q.nrows() * k * k) as f64;
        }
        let v = scatter_rows(v.as_ref(), &w.support, self.lights);
        self.seconds.eigen += t0.elapsed().as_secs_f64();
        Some(v)
    }

    /// The factor by which N is expected to have grown from the last fitted sample to the
    /// current one: per doubling, the growth the last two fitted sizes measured (taken per
    /// doubling between them: a fourfold step counts as two), clamped to
    /// `[WARM_GROWTH_MIN, 2]`, or [`WARM_GROWTH`] before there are two; raised to the number
    /// of doublings since the last fitted size (at least one). A block sized for one doubling
    /// after a fourfold step is too narrow to hold the new N and is redone twice as wide, which
    /// costs more than the step saves.
    fn n_growth(&self) -> f64 {
        let hs: Vec<[usize; 2]> = self.history.iter().copied().filter(|h| h[1] > 0).collect();
        let per = match hs.as_slice() {
            [.., a, b] => {
                let d = (b[0] as f64 / a[0] as f64).log2().max(1.0);
                (b[1] as f64 / a[1] as f64)
                    .powf(1.0 / d)
                    .clamp(WARM_GROWTH_MIN, 2.0)
            }
            _ => WARM_GROWTH,
        };
        let d = match hs.last() {
            Some(h) => (self.sample.len() as f64 / h[0] as f64).log2().max(1.0),
            None => 1.0,
        };
        per.powf(d)
    }
}

/// The subspace iteration's power steps run in f32 ([`Op32`], twice the f64 rate). The first
/// step in f32 costs nothing measurable (the energies agree with the f64 route's to 10⁻¹²), the
/// last one loses the directions whose eigenvalues are below ~10⁻⁶ of the largest: up to 10⁻⁸
/// of the total energy in the unit test. So every step runs in f32 only where the energy left
/// to the tail, `1 − energy`, is at least this (10⁻⁸ is then below 10⁻⁴ of it; the default
/// tolerance 0.05 leaves 1.25·10⁻³), else only the first.
///
/// Where every step does, the Rayleigh–Ritz product runs in f32 too, on an f32 image built
/// straight from the Gram's lower triangle ([`Op32::from_lower`]: no f64 copy of the operator,
/// 103 MB on the default scene, per call). Where the operator holds every sampled row (the
/// sample is every active row, or nothing is held out) the held-out rows' Gram is added into
/// that image once ([`Op32::add_held_out`]) instead of being applied through the rows in f64 at
/// every step: on Suzanne at 256², R = 32 (every one of its 11 018 rows sampled) the subspace
/// iterations took 29.2 and 32.0 s before and 22.0 and 23.4 s after, in two alternating pairs,
/// for the same N (1386) and model cost.
/// Its Ritz values are then the energies the vectors capture to within ~10⁻⁷ of the total
/// (the unit test) rather than exactly, so they are no longer guaranteed lower bounds; they
/// only choose N, and every loss the model reports is computed from the rows. Elsewhere that
/// product stays in f64, so the Ritz values are the exact energies of the computed vectors
/// whatever the steps' rounding. On the default scene at 256², R = 32 every route gives the
/// same N at every sample size, and the same model cost.
///
/// Where every step is f32 the iteration now ends without that product: the Nyström step
/// ([`nystrom_block`]) takes the vectors and values from the last power step's product, one
/// operator product fewer per fit (2.7·10¹⁰ f32 flops at the default scene's b = 1052). Its
/// values are lower bounds on the energies its vectors capture, pessimistic by a few vectors'
/// worth: on the default scene N is 457, 698 and 734 where the Rayleigh–Ritz values gave 455,
/// 696 and 733, the model 51.478 multiply-adds per pixel against 51.386 (+0.18 %), and the
/// subspace iterations' flops fall from 3.20 to 2.54·10¹¹ (in four alternating pairs on the
/// dump, 3.48–4.66 s against 3.82–5.62 s, 0.37 s less at the median pair).
const F32_LAST_STEP_MIN_BUDGET: f64 = 1e-4;

/// A symmetric non-negative operator in f32 for the power steps of the subspace iteration,
/// scaled by a power of two to a largest entry in [½, 1) with entries below 2⁻⁶⁰ of it set to
/// zero, so that with the unit columns of a power step every product is a normal f32.
struct Op32 {
    /// The `n × n` matrix, column-major.
    data: Vec<f32>,
    n: usize,
    unscale: f64,
}

impl Op32 {
    /// The f32 image of the symmetric matrix whose lower triangle is that of `g` (the upper
    /// one is not read), without an f64 copy of the whole matrix. It is written into `buf`'s
    /// allocation (its contents do not matter): the subspace iteration hands it the Gram
    /// update's scratch buffer, so that the 51 MB of the default scene's operator are neither
    /// allocated, zeroed nor faulted in again for each iteration.
    fn from_lower(g: MatRef<'_, f64>, mut buf: Vec<f32>) -> Op32 {
        let n = g.nrows();
        let big = (0..g.ncols())
            .map(|j| g.col(j).subrows(j, n - j).norm_max())
            .fold(0.0, f64::max);
        let (exponent, scale) = Op32::scale_of(big);
        let floor = 2f64.powi(-60);
        buf.resize(n * n, 0.0);
        fill_symmetric(
            g,
            faer::MatMut::from_column_major_slice_mut(&mut buf, n, n),
            |x| {
                let v = x * scale;
                if v.abs() < floor { 0.0 } else { v as f32 }
            },
        );
        Op32 {
            data: buf,
            n,
            unscale: 2f64.powi(exponent),
        }
    }

    fn a(&self) -> MatRef<'_, f32> {
        MatRef::from_column_major_slice(&self.data, self.n, self.n)
    }

    /// Adds `HᵀH` of the held-out rows of every batch in `kept` (on the lights `pos` maps to
    /// this operator's rows, see [`positions`]), in the operator's scale: f32 products over
    /// each batch's held rows, each batch scaled by a power of two (its entries below 2⁻⁶⁰ of
    /// its largest set to zero) so that no product is subnormal, as the fitted rows' Gram
    /// (see [`BasisCache::add_rows`]), and added into the f32 image. One `n × n` buffer holds
    /// each batch's product in turn (its lower triangle is overwritten).
    fn add_held_out(&mut self, kept: &[Kept], pos: &[usize]) {
        let n = self.n;
        let mut part = Mat::<f32>::zeros(n, n);
        for k in kept.iter().filter(|k| !k.hold.is_empty()) {
            // (`support × rows`: its transpose holds the rows.)
            let (ht, h_exp) = held_out_t32(k, pos, n);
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
            let mut a = faer::MatMut::from_column_major_slice_mut(&mut self.data, n, n);
            a.as_mut()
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

    /// The power of two `2^e` that takes `big` into [½, 1), as `(e, 2^-e)`.
    fn scale_of(big: f64) -> (i32, f64) {
        let exponent = if big > 0.0 {
            (big.log2().floor() as i32 + 1).clamp(-1000, 1000)
        } else {
            0
        };
        (exponent, 2f64.powi(-exponent))
    }

    /// `A q` with `q`'s columns scaled to unit length and back (the span is what a power step
    /// keeps; the scaling keeps the f32 products normal).
    fn apply(&self, q: MatRef<'_, f64>) -> Mat<f64> {
        let norms: Vec<f64> = (0..q.ncols()).map(|j| q.col(j).norm_l2()).collect();
        let inv: Vec<f64> = norms
            .iter()
            .map(|&n| if n > 0.0 { 1.0 / n } else { 0.0 })
            .collect();
        let q32 = to_f32_floored(q, |j| inv[j]);
        let y = matmul32(self.a(), q32.as_ref());
        map_columns(y.as_ref(), y.nrows(), true, |j, src, to| {
            let back = self.unscale * norms[j];
            for (d, &v) in to.iter_mut().zip(src) {
                *d = v as f64 * back;
            }
        })
    }
}

/// Writes into `out` the symmetric matrix whose lower triangle is that of `g` (square, the
/// size of `out`, contiguous columns), each entry through `f`; column by column in parallel
/// (a serial copy of the default scene's 3591² Gram took 0.1 s per subspace iteration).
/// Column `j` reads row `j` of `g` above the diagonal. Every entry of `out` is written.
fn fill_symmetric<T>(g: MatRef<'_, f64>, out: faer::MatMut<'_, T>, f: impl Fn(f64) -> T + Sync)
where
    T: faer::traits::ComplexField + Send,
{
    debug_assert!(g.nrows() == g.ncols() && out.nrows() == g.nrows() && out.ncols() == g.ncols());
    out.par_col_iter_mut().enumerate().for_each(|(j, col)| {
        let to = col_slice_mut(col);
        for (i, t) in to[..j].iter_mut().enumerate() {
            *t = f(g[(j, i)]);
        }
        let from = col_slice(g.col(j));
        for (t, &x) in to[j..].iter_mut().zip(&from[j..]) {
            *t = f(x);
        }
    });
}

/// `a` with column `j` multiplied by `scale(j)`, in f32, entries below 2⁻⁶⁰ set to zero (see
/// [`Op32`]).
fn to_f32_floored(a: MatRef<'_, f64>, scale: impl Fn(usize) -> f64 + Sync) -> Mat<f32> {
    let floor = 2f64.powi(-60);
    map_columns(a, a.nrows(), true, |j, src, to| {
        let s = scale(j);
        for (d, &v) in to.iter_mut().zip(src) {
            let v = v * s;
            *d = if v.abs() < floor { 0.0 } else { v as f32 };
        }
    })
}

fn matmul32(a: MatRef<'_, f32>, b: MatRef<'_, f32>) -> Mat<f32> {
    let mut c = Mat::<f32>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(c.as_mut(), Accum::Replace, a, b, 1.0, par());
    c
}

/// `y += Fᵀ (F q)`.
fn add_gram_product(y: &mut Mat<f64>, f: MatRef<'_, f64>, q: MatRef<'_, f64>) {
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

/// Rows per f32 partial Gram product in [`add_gram_f32`]: a whole batch (its fitted rows, 1638
/// of [`BATCH`]) in one product, so that the f64 adds after each product, which read the f32
/// partial Gram and rewrite the f64 one (26 and 52 MB for the default scene's lower triangles),
/// come once per batch instead of four times.
const GRAM_F32_ROWS: usize = BATCH;

/// `g[at[i], at[j]] += unscale · (FᵀF)[i, j]` on the lower triangle, for f32 rows `f` and
/// ascending positions `at` (one per column of `f`): the products of f32 entries run in f32
/// over [`GRAM_F32_ROWS`] rows at a time (twice the f64 rate), and the partial sums are added
/// in f64, each column of `g` by its own task. Transport entries are non-negative, so every
/// term of an entry has the entry's sign and each partial sum is accurate to about
/// `√2048 · 2⁻²⁴ ≈ 2.7·10⁻⁶` of the entry itself (of the largest entry for signed rows). `f`
/// must be scaled so that its products neither overflow nor leave the normal range (see
/// `add_rows`). `scratch` holds the partial products (grown to `w²` as needed; its contents
/// do not matter).
fn add_gram_f32(
    g: faer::MatMut<'_, f64>,
    f: MatRef<'_, f32>,
    unscale: f64,
    at: &[usize],
    scratch: &mut Vec<f32>,
) {
    let w = f.ncols();
    debug_assert_eq!(at.len(), w);
    if scratch.len() < w * w {
        scratch.resize(w * w, 0.0);
    }
    // Only the lower triangle is written (every entry of it) and read.
    let mut part = faer::MatMut::from_column_major_slice_mut(&mut scratch[..w * w], w, w);
    let mut g = g;
    let mut r = 0;
    while r < f.nrows() {
        let k = GRAM_F32_ROWS.min(f.nrows() - r);
        let fr = f.subrows(r, k);
        triangular::matmul(
            part.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Replace,
            fr.transpose(),
            BlockStructure::Rectangular,
            fr,
            BlockStructure::Rectangular,
            1.0,
            par(),
        );
        add_lower_at(g.as_mut(), part.as_ref(), at, |x| x as f64 * unscale);
        r += k;
    }
}

/// Grows the lower triangle of the square `g` to `new × new`, old entry `(i, j)` moving to
/// `(at[i], at[j])` (`at` ascending, one per old row) and every other entry zero. It moves in
/// place within `g`'s allocation, which is reserved with room for a sixteenth more lights (at
/// most `l`): the lights a later batch first reaches are few (the default scene's Gram went
/// from 3574 to 3588 and 3591 lights), and a fresh zeroed matrix for each (103 MB here,
/// allocated, faulted in and copied into) took 0.26 s of the Gram updates.
fn grow_lower(g: &mut Mat<f64>, at: &[usize], new: usize, l: usize) {
    let old = g.nrows();
    debug_assert_eq!(at.len(), old);
    debug_assert!(at.windows(2).all(|p| p[0] < p[1]) && at.last().is_none_or(|&a| a < new));
    // (The column stride is the row capacity; the column capacity is reserved alike.)
    if (g.col_stride().unsigned_abs()) < new {
        let cap = (new + new / 16).min(l.max(new));
        g.reserve(cap, cap);
    }
    g.resize_with(new, new, |_, _| 0.0);
    // Backwards, column by column and up each column: a destination `(at[i], at[j])` is never
    // left of or above a source still to be read, since `at[k] ≥ k`.
    for jo in (0..old).rev() {
        let jn = at[jo];
        for io in (jo..old).rev() {
            let v = g[(io, jo)];
            g[(at[io], jn)] = v;
        }
    }
    // The new lights' rows and columns (of the lower triangle) still hold moved-from values.
    let mut is_old = vec![false; new];
    for &a in at {
        is_old[a] = true;
    }
    for q in (0..new).filter(|&q| !is_old[q]) {
        for i in q..new {
            g[(i, q)] = 0.0;
        }
        for j in 0..q {
            g[(q, j)] = 0.0;
        }
    }
}

/// `g[at[i], at[j]] += to_f64(part[i, j])` on the lower triangle (`i ≥ j`), for ascending
/// positions `at` (one per column of the square `part`), each column of `g` by its own task;
/// the rest of `g` is left alone.
fn add_lower_at<T: Copy + Sync>(
    g: faer::MatMut<'_, f64>,
    part: MatRef<'_, T>,
    at: &[usize],
    to_f64: impl Fn(T) -> f64 + Sync,
) {
    let w = part.ncols();
    debug_assert_eq!(at.len(), w);
    debug_assert!(at.windows(2).all(|p| p[0] < p[1]));
    let mut src = vec![usize::MAX; g.ncols()];
    for (k, &c) in at.iter().enumerate() {
        src[c] = k;
    }
    // Whether `at` is a run of consecutive positions (the batch reaches every lit light).
    let run = at.last().is_none_or(|&last| last + 1 - at[0] == w);
    g.par_col_iter_mut().enumerate().for_each(|(c, col)| {
        let j = src[c];
        if j == usize::MAX {
            return;
        }
        let from = &col_slice(part.col(j))[j..];
        let to = col_slice_mut(col);
        if run {
            for (d, &x) in to[c..].iter_mut().zip(from) {
                *d += to_f64(x);
            }
        } else {
            for (&i, &x) in at[j..].iter().zip(from) {
                to[i] += to_f64(x);
            }
        }
    });
}

/// Randomized block subspace iteration for the leading eigenpairs of a symmetric positive
/// semi-definite `l × l` operator `apply`: `b` columns (the columns of `warm` first, then
/// uniform random ones), `iters` power steps with re-orthonormalisation, then a Rayleigh–Ritz
/// step, or with `nystrom` (and `iters ≥ 1`) a Nyström step on the last power step's product
/// instead ([`nystrom_block`]: no product with step `None`, unless it breaks down). Returns the
/// orthonormal block `Q` (`l × b`), the orthogonal `U` (`b × b`) whose product `Q U` holds the
/// `b` Ritz vectors, and their Ritz values, descending; where the Rayleigh–Ritz product
/// (`apply` with step `None`) is exact, the sum of the first `k` Ritz values is the energy the
/// first `k` vectors capture exactly (and at most the true top-`k` eigenvalue sum); the
/// Nyström values are at most those energies where the power steps are exact.
pub(crate) fn ritz(
    apply: impl Fn(MatRef<'_, f64>, Option<usize>) -> Mat<f64>,
    l: usize,
    b: usize,
    warm: Option<MatRef<'_, f64>>,
    iters: usize,
    nystrom: bool,
    rng: &mut Pcg64,
) -> Result<RitzBlock, CompressError> {
    let b = b.clamp(1, l);
    let w = warm.map_or(0, |w| w.ncols().min(b));
    // Only the basis the Rayleigh–Ritz step projects on must be orthonormal to rounding; the
    // ones before it need the span and a good conditioning. The starting block has that
    // already once its random columns have unit length: the warm ones are orthonormal, and
    // random directions in `l ≥ b` dimensions are nearly orthogonal to them and to each other
    // (`κ ≤ (1 + √(b/l)) / (1 − √(b/l))`, about 3 for the default scene's cold start), so it
    // goes to the first product without a QR pass.
    //
    // The warm columns, then random ones drawn column by column along column slices: the same
    // draws in the same order as element by element, where building and normalising the start
    // block took 15–30 ms per call on the default scene.
    let mut q = Mat::<f64>::zeros(l, b);
    if let Some(wm) = warm {
        q.as_mut().subcols_mut(0, w).copy_from(wm.subcols(0, w));
    }
    for j in w..b {
        let col = col_slice_mut(q.as_mut().col_mut(j));
        for x in col.iter_mut() {
            *x = rng.random_range(-1.0..1.0);
        }
        if iters > 0 {
            let norm = faer::ColRef::from_slice(col).norm_l2();
            if norm > 0.0 {
                for x in col.iter_mut() {
                    *x /= norm;
                }
            }
        }
    }
    let mut q = if iters == 0 {
        orthonormalise(q.as_ref())
    } else {
        q
    };
    for k in 0..iters {
        let y = apply(q.as_ref(), Some(k));
        if nystrom
            && k + 1 == iters
            && let Some(mut block) = nystrom_block(q.as_ref(), y.as_ref())?
        {
            block.products = iters;
            // The power steps' passes before the Nyström step's own.
            block.passes += iters - 1;
            return Ok(block);
        }
        q = if k + 1 == iters {
            orthonormalise(y.as_ref())
        } else {
            condition(y.as_ref())
        };
    }
    let z = apply(q.as_ref(), None);
    let small = matmul(q.as_ref().transpose(), z.as_ref());
    let mut block = ritz_of(q, small, 0.0)?;
    block.products = iters + 1;
    block.passes = iters + 1;
    Ok(block)
}

/// The Ritz block of `q` (orthonormal, `l × b`) from the `b × b` projected operator `small`
/// (symmetrised here), its eigenvalues less `shift`, clamped at 0; `products` is left 0.
fn ritz_of(q: Mat<f64>, small: Mat<f64>, shift: f64) -> Result<RitzBlock, CompressError> {
    let b = small.nrows();
    let small = Mat::from_fn(b, b, |i, j| 0.5 * (small[(i, j)] + small[(j, i)]));
    let evd = small
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "Rayleigh–Ritz eigen decomposition",
        })?;
    let sdiag = evd.S().column_vector();
    let lambda: Vec<f64> = (0..b).rev().map(|k| (sdiag[k] - shift).max(0.0)).collect();
    let u = Mat::from_fn(b, b, |i, j| evd.U()[(i, b - 1 - j)]);
    Ok(RitzBlock {
        q,
        u,
        lambda,
        products: 0,
        passes: 0,
        orthonormal: true,
    })
}

/// The shift of [`nystrom_block`], as a fraction of the largest column norm of `Y = A Q₁`
/// (about the largest eigenvalue): `2⁻²³`, the relative rounding of one f32 entry. It kept
/// `Q₁ᵀ Y_ν` positive definite on the default scene's fits and in the unit test's
/// rank-deficient case; where it does not, the Cholesky factorisation fails and the
/// Rayleigh–Ritz route serves. The eigenvalues it shifts below about `2⁻²³ λ₁` are clamped at
/// 0: they lie far below any `N`'s (the default scene's b-th is 5·10⁻⁶ λ₁).
const NYSTROM_SHIFT: f64 = 1.0 / (1u64 << 23) as f64;

/// The Ritz block from the last power step's product `Y = A Q₁` alone, without the
/// Rayleigh–Ritz product `A Q₂` (one of the subspace iteration's three operator products):
/// the Nyström approximation `A ≈ Y (Q₁ᵀ Y)⁻¹ Yᵀ` of the positive semi-definite `A`
/// (Halko, Martinsson & Tropp 2011, §5.4), taken of `A + νI` for a small shift ν and ν then
/// subtracted from its eigenvalues (Tropp et al. 2017, Alg. 3), so that the rounding of the
/// f32 products cannot make `Q₁ᵀ Y` indefinite. With `Y_ν = Q₂ R` (Cholesky QR) and
/// `Q₁ᵀ Y_ν = L Lᵀ`, the approximation is `Q₂ K Kᵀ Q₂ᵀ` with `K = R L⁻ᵀ`, so its eigenvectors
/// are `Q₂ U` for the eigenvectors `U` of `K Kᵀ` (`b × b`): vectors in the span the
/// Rayleigh–Ritz step would use, `range(A Q₁)`, whose values bound the energies the vectors
/// capture from below in exact arithmetic (`A ⪰` its Nyström approximation), so `N` chosen on
/// them is never too small. `Q₁` need not be orthonormal (only of full rank). `None` where a
/// Cholesky factorisation breaks down: the caller then takes the Rayleigh–Ritz route.
fn nystrom_block(
    q1: MatRef<'_, f64>,
    y: MatRef<'_, f64>,
) -> Result<Option<RitzBlock>, CompressError> {
    let b = q1.ncols();
    let big = (0..b).map(|j| y.col(j).norm_l2()).fold(0.0f64, f64::max);
    if !(big.is_finite() && big > 0.0) {
        return Ok(None);
    }
    let nu = NYSTROM_SHIFT * big;
    let mut yn = y.to_owned();
    for j in 0..b {
        let from = col_slice(q1.col(j));
        for (d, &v) in col_slice_mut(yn.as_mut().col_mut(j)).iter_mut().zip(from) {
            *d += nu * v;
        }
    }
    if b == 0 || yn.nrows() < b {
        return Ok(None);
    }
    let bn = matmul(q1.transpose(), yn.as_ref());
    let bn = Mat::from_fn(b, b, |i, j| 0.5 * (bn[(i, j)] + bn[(j, i)]));
    let Some((q2, r, passes, probe)) = chol_qr_r(yn, 2, true, Some(NYSTROM_ORTH_MAX)) else {
        return Ok(None);
    };
    let Ok(llt) = bn.llt(Side::Lower) else {
        return Ok(None);
    };
    // Kᵀ = L⁻¹ Rᵀ.
    let mut kt = r.transpose().to_owned();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(llt.L(), kt.as_mut(), par());
    let m = matmul(kt.as_ref().transpose(), kt.as_ref());
    let mut block = ritz_of(q2, m, nu)?;
    block.orthonormal = probe.is_none_or(|p| p <= ORTHONORMAL_PROBE);
    block.passes = passes;
    Ok(Some(block))
}

/// How far from orthonormal ([`orthogonality_probe`]) the Nyström step lets its `Q₂` be after
/// one Cholesky QR pass, skipping the second (a fifth of a fit's `a b²` work; the default
/// scene's fits, 0.26–0.48 s less subspace iteration in three alternating pairs on the dump,
/// with the same N and cost). Its values are then those of `Q₂ M Q₂ᵀ` to a relative
/// `‖Q₂ᵀQ₂ − I‖`, and its vectors `Q₂ U` orthonormal to the same: both far inside what choosing
/// N and warm-starting the next fit need. Where the probe is above [`ORTHONORMAL_PROBE`] the
/// basis that is used is made orthonormal again from its `N` columns ([`BasisCache::basis`]).
/// On the default scene one pass already leaves 10⁻¹³–10⁻¹⁵ at each of the three fits (the
/// power step's product is graded, and Cholesky QR is accurate on graded columns), where
/// `u κ²` would allow far more.
const NYSTROM_ORTH_MAX: f64 = 1e-5;

/// A `Q` whose [`orthogonality_probe`] is at most this counts as orthonormal to rounding: the
/// model stores the basis in f32, whose rounding leaves ~10⁻⁸.
const ORTHONORMAL_PROBE: f64 = 1e-10;

/// What [`ritz`] returns: the Ritz vectors are `Q U`.
pub(crate) struct RitzBlock {
    /// Orthonormal, `l × b`.
    pub q: Mat<f64>,
    /// Orthogonal, `b × b`, columns by descending Ritz value.
    pub u: Mat<f64>,
    /// The Ritz values, descending.
    pub lambda: Vec<f64>,
    /// Operator products made: `iters + 1`, or `iters` where the Nyström step finished.
    pub products: usize,
    /// Cholesky QR passes made: one per power step and two for the last, or one for the last
    /// where the Nyström step stopped after it.
    pub passes: usize,
    /// Whether `Q` is orthonormal to rounding ([`ORTHONORMAL_PROBE`]; else to
    /// [`NYSTROM_ORTH_MAX`]).
    pub orthonormal: bool,
}

/// The last subspace iteration's Ritz basis, kept unrotated: the Ritz vectors are `Q U`, and
/// forming them costs `2 a b²` flops (0.17 s of each of the default scene's fits), but a fit
/// whose sample then grows for N's stability only warm-starts the next one, which needs the
/// span alone, and that is `Q`'s. The basis that is used forms its `N` vectors only
/// ([`BasisCache::basis`]).
struct Warm {
    /// Orthonormal `a × b` (to [`NYSTROM_ORTH_MAX`] where not `orthonormal`), on `support`.
    q: Mat<f64>,
    /// `b × b` orthogonal, columns by descending Ritz value.
    u: Mat<f64>,
    /// The lit lights of the fit, ascending.
    support: Vec<usize>,
    /// The N chosen with it.
    n: usize,
    /// Whether `q` is orthonormal to rounding.
    orthonormal: bool,
}

impl Warm {
    /// The first `k` Ritz vectors, on the fit's support.
    fn vectors(&self, k: usize) -> Mat<f64> {
        matmul(self.q.as_ref(), self.u.as_ref().subcols(0, k))
    }

    /// The start block of a fit of `b` columns on the lights `to` (which contain the fit's:
    /// lights only become lit as the sample grows): `Q` where all of it fits, any basis of
    /// its span serving, else the first `b` Ritz vectors.
    fn start(&self, b: usize, to: &[usize], l: usize) -> Mat<f64> {
        let m = if b >= self.q.ncols() {
            None
        } else {
            Some(self.vectors(b))
        };
        let m = m.as_ref().map_or(self.q.as_ref(), |m| m.as_ref());
        if to == self.support.as_slice() {
            return m.to_owned();
        }
        // Row `i` of the start is the fit's row for light `to[i]`, or zero for a light the fit
        // did not reach: copied column by column in parallel (through an `l`-row scatter and
        // serial copies, the default scene's two warm fits took 0.015–0.08 s each here in
        // instrumented runs, 0.004 and 0.03 s now).
        let mut from = vec![usize::MAX; l];
        for (k, &light) in self.support.iter().enumerate() {
            from[light] = k;
        }
        map_columns(m, to.len(), true, |_, src, dst| {
            for (d, &light) in dst.iter_mut().zip(to) {
                let k = from[light];
                *d = if k == usize::MAX { 0.0 } else { src[k] };
            }
        })
    }
}

/// Number of leading terms of `lambda` (descending energies, a prefix of a spectrum whose
/// total is `total`) holding the fraction `energy`; `None` when the prefix does not. With
/// `complete` (the prefix is the whole spectrum) the count never fails.
fn count_for_energy(lambda: &[f64], total: f64, energy: f64, complete: bool) -> Option<usize> {
    if total <= 0.0 || lambda.is_empty() {
        return Some(1);
    }
    if energy >= 1.0 {
        // Numerical rank of the sample.
        let tol = lambda[0] * 1e-26;
        return Some(lambda.iter().filter(|&&x| x > tol).count().max(1));
    }
    let target = energy * total;
    let mut acc = 0.0;
    for (k, &x) in lambda.iter().enumerate() {
        acc += x;
        if acc >= target {
            return Some(k + 1);
        }
    }
    complete.then_some(lambda.len())
}

/// Fits the global basis to the cached sample grown to `sample_rows` active pixels (see the
/// module doc for the route and the choice of N). `progress(rows, of)` is told the sample
/// rows fetched so far and those of the sample being reached. The basis is finished only
/// where `used` says it will be used: a sample that will be grown for N's stability is not
/// used for anything but its N and its history, so its basis comes back without its vectors
/// (`v` has no columns: its N is the last of `n_by_sample`), its Gram `VᵀV` and its support
/// (empty) and without the loss estimate (`loss2_est` NaN); on the default scene that saves
/// 0.05–0.1 s of `VᵀV` and 7.9·10⁹ flops of `Q U` (the report's eigen flops) per growing
/// attempt.
pub(crate) fn global_basis(
    cache: &mut BasisCache,
    source: &dyn TransportSource,
    sample_rows: usize,
    energy: f64,
    held_out: bool,
    progress: &dyn Fn(usize, usize),
    used: &dyn Fn(&GlobalBasis) -> bool,
) -> Result<GlobalBasis, CompressError> {
    let l = source.lights();
    let p = cache.active.len();
    let target = sample_rows.min(p);
    // A large first sample is reached by doublings from COLD_SAMPLE rows, each subspace
    // iteration warm-started from the last: a cold start needs b ≈ s/4 columns (all l of them
    // at 32768 rows of the default scene: 132 s), the chain only ≈ 1.25 N at each step.
    if cache.warm.is_none() && cache.sample.is_empty() && energy < 1.0 - 1e-8 {
        let mut s = COLD_SAMPLE;
        while s < target {
            cache.grow_to(source, s, progress)?;
            if cache.max_abs > 0.0 {
                let n = cache.sample.len();
                let chosen = cache.choose(energy, held_out && n >= 64 && n < p)?;
                cache.history.push([n, chosen.unwrap_or(0)]);
            }
            s *= 2;
        }
    }
    cache.grow_to(source, target, progress)?;
    let first = || Mat::from_fn(l, 1, |i, _| if i == 0 { 1.0 } else { 0.0 });
    // The basis, or (for the subspace iteration's, formed only if used) how many of the last
    // fit's Ritz vectors it takes.
    let (v, fitted, cv) = if energy >= 1.0 - 1e-8 {
        (Some(exact_basis(cache, source, energy)?), None, false)
    } else if cache.max_abs == 0.0 {
        (Some(first()), None, false)
    } else {
        let s = cache.sample.len();
        let cv = held_out && s >= 64 && s < p;
        let chosen = cache.choose(energy, cv)?;
        cache.history.push([s, chosen.unwrap_or(0)]);
        // No N met the target: every vector of the last fit.
        (None, Some(chosen.unwrap_or(usize::MAX)), cv)
    };
    let s = cache.sample.len();
    let norm2_all = cache.norm2_fit + cache.norm2_hold;
    let mut basis = GlobalBasis {
        v: Mat::zeros(l, 0),
        gram: BasisGram::new(Mat::zeros(0, 0)),
        sample: cache.sample.clone(),
        norm2_est: norm2_all * p as f64 / s as f64,
        loss2_est: f64::NAN,
        n_by_sample: cache.history.clone(),
        held_out: cv,
        support: Vec::new(),
        v_support: Mat::zeros(0, 0),
    };
    if used(&basis) {
        let v = match (v, fitted) {
            (Some(v), _) => v,
            (None, Some(k)) => cache.basis(k).unwrap_or_else(first),
            (None, None) => first(),
        };
        // Round to the f32 values the model stores; all error accounting uses these.
        basis.v = Mat::from_fn(v.nrows(), v.ncols(), |i, j| v[(i, j)] as f32 as f64);
        // No Gram update follows a basis that is used (a retry for the budget regrows it).
        cache.gram_scratch = Vec::new();
        basis.gram = BasisGram::of(basis.v.as_ref());
        (basis.support, basis.v_support) = GlobalBasis::support_of(basis.v.as_ref());
        // Budget estimates: the loss on the held-out rows when N was chosen on them, else the
        // in-sample loss over every sampled row (optimistic, exact when every row is sampled).
        let t0 = Instant::now();
        let b = &basis;
        basis.loss2_est = if cv {
            let loss2_of =
                |x: Mat<f64>| crate::rows::global_loss2(cache.norm2_hold, x.as_ref(), &b.gram);
            let mut loss2 = loss2_of(cache.hold_times_f32(&b.support, b.v_support.as_ref()));
            if loss2 < HOLD_F32_MIN_LOSS * cache.norm2_hold {
                loss2 = loss2_of(cache.hold_times(&b.support, b.v_support.as_ref()));
            }
            loss2 * p as f64 / cache.hold_rows as f64
        } else {
            in_sample_loss2(cache, b.v.as_ref(), b.gram.g.as_ref()) * p as f64 / s as f64
        };
        cache.seconds.choose += t0.elapsed().as_secs_f64();
    }
    Ok(basis)
}

/// The held-out loss estimate `‖H‖² − 2‖H V‖² + Σ x G xᵀ` is taken from f32 products
/// ([`BasisCache::hold_times_f32`]) where it is at least this fraction of `‖H‖²`, and
/// recomputed in f64 below it. Its cancellation loses about `2 ⟨E, H V⟩` for the products'
/// rounding `E`: at most `2 ‖E‖ ‖H V‖ ≲ 10⁻⁵ ‖H‖²` (Cauchy–Schwarz, with `E` a few 10⁻⁶ of
/// `H V`), 5 % of an estimate at this floor, and far less in practice, where the rounding has
/// no sign: 1–5·10⁻⁸ `‖H‖²` in `tests::the_f32_held_out_loss_estimate_matches_the_f64_one`
/// (10⁻⁵ of its lossy case's estimate); the sample's own error is 10–30 %. Near-exact fits
/// (the hard cases' low-rank rows, a tiny tolerance) fall under it and keep the f64 route,
/// whose estimate resolves losses down to ~10⁻¹⁵ of `‖H‖²`. On the default scene (256²,
/// R = 32) the held-out loss is 1.3·10⁻³ of `‖H‖²`; the f64 products there are 3.5·10¹⁰
/// flops (6554 rows), and the stage that holds them read 0.47–1.00 s against 0.70–1.25 s in
/// five alternating rounds.
const HOLD_F32_MIN_LOSS: f64 = 2e-4;

/// `Σ_sampled ‖t (I − V Vᵀ)‖²` for any `V` with Gram `G = VᵀV`, from the cached fit and
/// held-out rows: `‖F‖² − 2 tr(Vᵀ A V) + tr(G Vᵀ A V)` with `A = FᵀF + HᵀH`. `v` (`l × N`)
/// lies on the lit lights (the rest of `A` is zero) and is restricted to them.
fn in_sample_loss2(cache: &mut BasisCache, v: MatRef<'_, f64>, g: MatRef<'_, f64>) -> f64 {
    let lit = cache.support();
    let op = cache.operator(&lit);
    let v = gather_rows(v, &lit);
    let av = cache.apply(op.as_ref(), &lit, v.as_ref(), true);
    let m = matmul(v.transpose(), av.as_ref());
    let mut tr = 0.0;
    let mut trg = 0.0;
    for i in 0..m.nrows() {
        tr += m[(i, i)];
        for j in 0..m.ncols() {
            trg += g[(i, j)] * m[(j, i)];
        }
    }
    (cache.norm2_fit + cache.norm2_hold - 2.0 * tr + trg).max(0.0)
}

/// Near-lossless energies: the thin SVD of the sampled rows (refetched), which resolves small
/// singular values that a Gram matrix would square away.
fn exact_basis(
    cache: &BasisCache,
    source: &dyn TransportSource,
    energy: f64,
) -> Result<Mat<f64>, CompressError> {
    let l = source.lights();
    let rows = fetch_rows(source, &cache.sample)?;
    let s = cache.sample.len();
    let scale = rows.iter().fold(0.0f32, |m, &x| m.max(x.abs())) as f64;
    if scale == 0.0 {
        return Ok(Mat::from_fn(l, 1, |i, _| if i == 0 { 1.0 } else { 0.0 }));
    }
    let sm = Mat::from_fn(s, l, |i, j| rows[i * l + j] as f64 / scale);
    let svd = sm
        .transpose()
        .thin_svd()
        .map_err(|_| CompressError::Factorization { what: "sample SVD" })?;
    let sv = svd.S().column_vector();
    let lambda: Vec<f64> = (0..sv.nrows()).map(|k| sv[k] * sv[k]).collect();
    let total: f64 = lambda.iter().sum();
    let n = count_for_energy(&lambda, total, energy, true).unwrap_or(lambda.len());
    Ok(svd.U().subcols(0, n.min(sv.nrows())).to_owned())
}

/// The indices of the `true` entries, ascending.
fn lit_list(lit: &[bool]) -> Vec<usize> {
    (0..lit.len()).filter(|&j| lit[j]).collect()
}

/// `pos[j]`: the index of light `j` in `support`, `usize::MAX` off it.
fn positions(support: &[usize], l: usize) -> Vec<usize> {
    let mut pos = vec![usize::MAX; l];
    for (i, &j) in support.iter().enumerate() {
        pos[j] = i;
    }
    pos
}

/// The held-out rows of one kept batch as f64 on the lights of a support (`pos` from
/// [`positions`]), transposed (`support × rows`). Entries off the support are dropped: the
/// support is either every lit light or the lights where the basis has non-zero rows (a lit
/// light whose components all round to zero in f32 is not on it), and `H V = H[:, s] V[s, :]`
/// either way.
fn held_out_t(k: &Kept, pos: &[usize], a: usize) -> Mat<f64> {
    held_out_t_as(k, pos, a, |x| x as f64)
}

/// [`held_out_t`] in f32, scaled by a power of two to a largest entry in [½, 1) with the
/// entries below 2⁻⁶⁰ of it set to zero (so that no product with a unit vector is subnormal,
/// as in [`Op32`]): `(Hᵀ · 2^-e, e)`.
fn held_out_t32(k: &Kept, pos: &[usize], a: usize) -> (Mat<f32>, i32) {
    let nc = k.cols.len();
    let big = k
        .hold
        .iter()
        .flat_map(|&r| &k.data[r * nc..(r + 1) * nc])
        .fold(0.0f32, |m, &x| m.max(x.abs()));
    let (exp, scale) = Op32::scale_of(big as f64);
    let floor = 2f64.powi(-60);
    let ht = held_out_t_as(k, pos, a, |x| {
        let v = x as f64 * scale;
        if v.abs() < floor { 0.0 } else { v as f32 }
    });
    (ht, exp)
}

/// [`held_out_t`] with each entry through `f`.
fn held_out_t_as<T>(k: &Kept, pos: &[usize], a: usize, f: impl Fn(f32) -> T + Sync) -> Mat<T>
where
    T: faer::traits::ComplexField + Send,
{
    let nc = k.cols.len();
    // One column per held-out row, so that the rows fill in parallel.
    let mut ht = Mat::<T>::zeros(a, k.hold.len());
    ht.as_mut()
        .par_col_iter_mut()
        .zip(k.hold.par_iter())
        .for_each(|(col, &r)| {
            let to = col_slice_mut(col);
            for (&j, &x) in k.cols.iter().zip(&k.data[r * nc..(r + 1) * nc]) {
                if let Some(&c) = pos.get(j).filter(|&&c| c != usize::MAX) {
                    to[c] = f(x);
                }
            }
        });
    ht
}

/// A source that serves the rows the global basis sampled from its cache and fetches the
/// others from `inner`: the pass over the tiles then traces only the unsampled pixels (the
/// default scene at 256², R = 32: 10 467 of 43 235). The rows are the very values `inner`
/// gave, so the model is the same bit for bit.
pub(crate) struct CachedRows<'a> {
    pub inner: &'a dyn TransportSource,
    pub cache: Option<&'a BasisCache>,
    pub stash: RowStash,
}

/// Rows per source call of [`CachedRows::prefetch`].
const PREFETCH_CHUNK: usize = 128;

/// Unsampled rows traced for the μ estimate (its patches around sample points: ≈ 760
/// rows of the default scene), kept until the pass over the tiles asks for them once more, so that they
/// are traced once. While `keeping`, traced rows are kept and kept ones are copied; after it,
/// a kept row is handed out once and dropped.
#[derive(Default)]
pub(crate) struct RowStash {
    rows: std::sync::Mutex<HashMap<u32, Vec<f32>>>,
    keeping: std::sync::atomic::AtomicBool,
}

impl RowStash {
    /// Starts or stops keeping traced rows.
    pub(crate) fn keep(&self, on: bool) {
        self.keeping.store(on, std::sync::atomic::Ordering::Relaxed);
    }

    fn rows(&self) -> std::sync::MutexGuard<'_, HashMap<u32, Vec<f32>>> {
        self.rows.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl TransportSource for CachedRows<'_> {
    fn width(&self) -> usize {
        self.inner.width()
    }
    fn height(&self) -> usize {
        self.inner.height()
    }
    fn lights(&self) -> usize {
        self.inner.lights()
    }
    fn active(&self, pixel: usize) -> bool {
        self.inner.active(pixel)
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), crate::SourceError> {
        let Some(cache) = self.cache else {
            return self.inner.rows(pixels, out);
        };
        let l = self.inner.lights();
        let mut missing = Vec::new();
        for (k, &p) in pixels.iter().enumerate() {
            if !cache.kept_row(p, &mut out[k * l..(k + 1) * l]) {
                missing.push(k);
            }
        }
        let keeping = self
            .stash
            .keeping
            .load(std::sync::atomic::Ordering::Relaxed);
        {
            let mut kept = self.stash.rows();
            if !kept.is_empty() {
                missing.retain(|&k| {
                    let p = pixels[k];
                    let row = if keeping {
                        kept.get(&p).cloned()
                    } else {
                        kept.remove(&p)
                    };
                    match row {
                        Some(r) => {
                            out[k * l..(k + 1) * l].copy_from_slice(&r);
                            false
                        }
                        None => true,
                    }
                });
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        if missing.len() == pixels.len() {
            self.inner.rows(pixels, out)?;
        } else {
            let wanted: Vec<u32> = missing.iter().map(|&k| pixels[k]).collect();
            let mut buf = vec![0.0f32; wanted.len() * l];
            self.inner.rows(&wanted, &mut buf)?;
            for (m, &k) in missing.iter().enumerate() {
                out[k * l..(k + 1) * l].copy_from_slice(&buf[m * l..(m + 1) * l]);
            }
        }
        if keeping {
            let mut kept = self.stash.rows();
            for &k in &missing {
                kept.insert(pixels[k], out[k * l..(k + 1) * l].to_vec());
            }
        }
        Ok(())
    }
}

impl CachedRows<'_> {
    /// Traces, once each, the rows of `pixels` that neither the sample's cache nor the stash
    /// holds, and puts them in the stash (which must be keeping, [`RowStash::keep`]), in
    /// chunks of [`PREFETCH_CHUNK`] fetched in parallel, each chunk's time inside the source
    /// added to `rows` (summed over threads, as the other fetches). Callers that then ask
    /// for overlapping sets of rows from several threads at once (the μ estimate's patches
    /// around nearby centres) find them all here: without it, two of them could both miss a
    /// row and trace it twice.
    pub(crate) fn prefetch(
        &self,
        pixels: &[u32],
        rows: &std::sync::atomic::AtomicU64,
    ) -> Result<(), CompressError> {
        let Some(cache) = self.cache else {
            return Ok(());
        };
        let l = self.inner.lights();
        let wanted: Vec<u32> = {
            let kept = self.stash.rows();
            let mut seen = std::collections::HashSet::new();
            pixels
                .iter()
                .copied()
                .filter(|p| !cache.kept_at.contains_key(p) && !kept.contains_key(p))
                .filter(|&p| seen.insert(p))
                .collect()
        };
        // Every chunk's result, in order: the error reported is the first chunk's that failed,
        // whatever the schedule.
        let fetched: Vec<Result<(), CompressError>> = wanted
            .par_chunks(PREFETCH_CHUNK)
            .map(|chunk| {
                let t0 = Instant::now();
                let mut buf = Vec::new();
                let fetched = fetch_rows_into(self.inner, chunk, &mut buf);
                crate::rows::Timers::add(rows, t0);
                fetched?;
                let mut kept = self.stash.rows();
                for (&p, row) in chunk.iter().zip(buf.chunks_exact(l)) {
                    kept.insert(p, row.to_vec());
                }
                Ok(())
            })
            .collect();
        fetched.into_iter().collect()
    }

    /// The rows of `pixels` on the lights of `support` (ascending, as its runs
    /// `support_runs`): row `k` at `t[k s .. (k + 1) s]` (`t` must be zero), and each whole
    /// row's squared norm pushed onto `norm2`, bit for bit as [`sum_squares`] of the full row
    /// gives it. A cached row goes from its batch's lights to the support directly, where the
    /// full row of `l` entries (zeroed, scattered, checked for non-finite entries again and
    /// read once more for its norm and its support) was four passes over 24 KB per row on the
    /// default scene; the others are fetched from the source (`buf` holds them). Returns the
    /// time spent in that fetch, which the caller counts as the source's rather than its own.
    pub(crate) fn rows_on_support(
        &self,
        pixels: &[u32],
        support_runs: &[IndexRun],
        t: &mut [f32],
        norm2: &mut Vec<f64>,
        buf: &mut Vec<f32>,
    ) -> Result<std::time::Duration, CompressError> {
        let l = self.inner.lights();
        let s: usize = support_runs.iter().map(|r| r.len).sum();
        debug_assert_eq!(t.len(), pixels.len() * s);
        let first = norm2.len();
        norm2.resize(first + pixels.len(), 0.0);
        let mut missing = Vec::new();
        for (k, &p) in pixels.iter().enumerate() {
            let row = &mut t[k * s..(k + 1) * s];
            match self
                .cache
                .and_then(|c| c.kept_on_support(p, support_runs, l, row))
            {
                Some(n2) => norm2[first + k] = n2,
                None => missing.push(k),
            }
        }
        if missing.is_empty() {
            return Ok(std::time::Duration::ZERO);
        }
        let wanted: Vec<u32> = missing.iter().map(|&k| pixels[k]).collect();
        let t0 = Instant::now();
        fetch_rows_into(self, &wanted, buf)?;
        let fetching = t0.elapsed();
        for (row, &k) in buf.chunks_exact(l).zip(&missing) {
            norm2[first + k] = sum_squares(row);
            gather_runs(row, support_runs, &mut t[k * s..(k + 1) * s]);
        }
        Ok(fetching)
    }
}

/// `Σ x²` of a row of `l` entries that is zero outside the lights of `runs` (`vals` on them,
/// as [`gather_runs`] lays them out), bit for bit as [`sum_squares`] of the whole row: the
/// same eight lanes by light index (zeros add nothing exactly), each summed in light order,
/// and the entries past the last multiple of eight summed apart, as there.
fn sum_squares_on_runs(vals: &[f32], runs: &[IndexRun], l: usize) -> f64 {
    let mut acc = [0.0f64; 8];
    let body = l - l % 8;
    let mut tail = 0.0f64;
    for r in runs {
        let (mut j, end) = (r.from, r.from + r.len);
        let v = &vals[r.at..r.at + r.len];
        let mut i = 0;
        // Up to the next multiple of eight, one lane at a time.
        while j < end && j % 8 != 0 && j < body {
            acc[j % 8] += v[i] as f64 * v[i] as f64;
            j += 1;
            i += 1;
        }
        // Whole groups of eight, lane k taking light 8m + k.
        let whole = (end.min(body).saturating_sub(j)) / 8 * 8;
        for c in v[i..i + whole].chunks_exact(8) {
            for (a, &x) in acc.iter_mut().zip(c) {
                *a += x as f64 * x as f64;
            }
        }
        j += whole;
        i += whole;
        while j < end && j < body {
            acc[j % 8] += v[i] as f64 * v[i] as f64;
            j += 1;
            i += 1;
        }
        while j < end {
            tail += v[i] as f64 * v[i] as f64;
            j += 1;
            i += 1;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// The columns `cols` of `m`.
pub(crate) fn gather_cols(m: MatRef<'_, f64>, cols: &[usize]) -> Mat<f64> {
    Mat::from_fn(m.nrows(), cols.len(), |i, j| m[(i, cols[j])])
}

/// An `l`-row matrix with row `rows[i]` = row `i` of `m` and zeros elsewhere.
fn scatter_rows(m: MatRef<'_, f64>, rows: &[usize], l: usize) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(l, m.ncols());
    for (j, col) in out.col_iter_mut().enumerate() {
        let to = col_slice_mut(col);
        for (&r, &v) in rows.iter().zip(m.col(j).iter()) {
            to[r] = v;
        }
    }
    out
}

/// Orthonormal basis of the column span of `a`: the Q factor of its thin QR with R's diagonal
/// positive (the column signs kept). Two Cholesky QR passes (CholQR2) where they are stable,
/// a Householder QR otherwise.
fn orthonormalise(a: MatRef<'_, f64>) -> Mat<f64> {
    chol_qr(a, 2).unwrap_or_else(|| householder_q(a))
}

/// A basis of the column span of `a` for the next power step, where only the span and a good
/// conditioning matter: one Cholesky QR pass (orthogonal to about `u κ(A)² ≤ 10⁻²`), or
/// Householder where that pass is not stable.
fn condition(a: MatRef<'_, f64>) -> Mat<f64> {
    chol_qr(a, 1).unwrap_or_else(|| householder_q(a))
}

/// Cholesky QR in `passes` passes (CholQR2 for two): `Q₁ = A R₁⁻¹` with `R₁ᵀ R₁ = AᵀA`, then
/// the same on `Q₁`. Each pass is a symmetric Gram product and a triangular solve (`2 m n²`
/// flops for `m × n`), both level-3 kernels, where a Householder QR with its explicit Q takes
/// `4 m n²` with half of them in level-2 panels: on the subspace iteration's blocks
/// (3587 × 1000) two passes take 0.21 s against 0.30 s. In exact arithmetic it is the same Q.
///
/// One pass leaves an orthogonality error of about `u κ(A)²`, the second removes it while
/// `κ(A) ≲ u^(−1/2) ≈ 10⁸` (Yamamoto et al. 2015). `None` (use Householder) when the first
/// Cholesky breaks down or its diagonal spans more than 10⁷ (κ at least that large; rank
/// deficient blocks, such as the hard cases' rank-one rows, end here), or when the second
/// pass is not close to the identity (its factor's diagonal outside [0.9, 1.1]).
fn chol_qr(a: MatRef<'_, f64>, passes: usize) -> Option<Mat<f64>> {
    if a.ncols() == 0 || a.nrows() < a.ncols() {
        return None;
    }
    chol_qr_r(a.to_owned(), passes, false, None).map(|(q, ..)| q)
}

/// [`chol_qr`] on `a` in place (`a` at least as tall as wide, with a column), with the upper
/// triangular `R` of `A = Q R` (the product of the passes' factors `Lᵀ`) where `with_r`, else
/// an empty matrix. With `enough = Some(t)` the passes stop after the first where
/// [`orthogonality_probe`] puts `Q` within `t` of orthonormal. Also returns the passes made
/// and, where they stopped early, that probe.
#[expect(clippy::type_complexity, reason = "a private helper's four results")]
fn chol_qr_r(
    mut q: Mat<f64>,
    passes: usize,
    with_r: bool,
    enough: Option<f64>,
) -> Option<(Mat<f64>, Mat<f64>, usize, Option<f64>)> {
    debug_assert!(q.ncols() > 0 && q.nrows() >= q.ncols());
    let n = q.ncols();
    let mut r = Mat::<f64>::zeros(0, 0);
    for pass in 0..passes {
        let mut g = Mat::<f64>::zeros(n, n);
        triangular::matmul(
            g.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Replace,
            q.as_ref().transpose(),
            BlockStructure::Rectangular,
            q.as_ref(),
            BlockStructure::Rectangular,
            1.0,
            par(),
        );
        let llt = g.llt(Side::Lower).ok()?;
        let l = llt.L();
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for k in 0..l.nrows() {
            let d = l[(k, k)];
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let ok = if pass == 0 {
            lo.is_finite() && lo > 1e-7 * hi
        } else {
            lo >= 0.9 && hi <= 1.1
        };
        if !ok {
            return None;
        }
        // Q ← Q L⁻ᵀ, i.e. Qᵀ ← L⁻¹ Qᵀ.
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            l,
            q.as_mut().transpose_mut(),
            par(),
        );
        if with_r {
            // A = Q_new Lᵀ R_old.
            let mut lt = Mat::<f64>::zeros(n, n);
            for j in 0..n {
                for i in j..n {
                    lt[(j, i)] = l[(i, j)];
                }
            }
            r = if pass == 0 {
                lt
            } else {
                matmul(lt.as_ref(), r.as_ref())
            };
        }
        if let Some(t) = enough.filter(|_| pass + 1 < passes) {
            let probe = orthogonality_probe(q.as_ref());
            if probe <= t {
                return Some((q, r, pass + 1, Some(probe)));
            }
        }
    }
    Some((q, r, passes, None))
}

/// An estimate of `‖QᵀQ − I‖₂` from four fixed ±1 probe vectors `x`: the largest
/// `‖Qᵀ(Q x) − x‖ / ‖x‖`, a lower bound that is near the norm for the diffuse errors a
/// Cholesky QR pass leaves (`4 · 4 m n` flops, against the `2 m n²` of a pass).
fn orthogonality_probe(q: MatRef<'_, f64>) -> f64 {
    let n = q.ncols();
    let x = Mat::<f64>::from_fn(n, 4, |i, j| {
        let h = (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15) >> (13 + 7 * j);
        if h & 1 == 0 { 1.0 } else { -1.0 }
    });
    let z = matmul(q.transpose(), matmul(q, x.as_ref()).as_ref()) - &x;
    (0..4)
        .map(|j| z.col(j).norm_l2() / x.col(j).norm_l2())
        .fold(0.0, f64::max)
}

/// The Q factor of a Householder thin QR of `a`, column signs kept (R's diagonal positive).
fn householder_q(a: MatRef<'_, f64>) -> Mat<f64> {
    let qr = a.qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let mut q = q;
    for j in 0..q.ncols() {
        if r[(j, j)] < 0.0 {
            for i in 0..q.nrows() {
                q[(i, j)] = -q[(i, j)];
            }
        }
    }
    q
}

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
    /// leaves every value within ~10⁻¹³ of `‖x_i‖²` of the f64 product's, in 0.6 of its time
    /// (the two quadratic forms of every pixel, its tile's loss and its leaf's energy, were
    /// 2.9 of the default scene's 17.8 thread-seconds of projection and blocks, at 35 GFLOP/s).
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
        let xf = crate::linalg::map_columns(x, p, false, |_, src, to: &mut [f32]| {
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
            crate::linalg::par_for(p, n, n),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A warm start kept unrotated ([`Warm`]) hands the next fit the span of the Ritz vectors
    /// where all of it fits and the leading Ritz vectors `Q U` where it does not, on a support
    /// that has grown by lights the fit did not see (zero rows there); the same start rotated
    /// or not gives the next fit the same Ritz values.
    #[test]
    fn a_warm_start_is_the_span_or_the_leading_ritz_vectors() -> Result<(), CompressError> {
        let (a, b, l) = (60, 24, 80);
        let f = conditioned(200, a, 1e4, 11);
        let g = matmul(f.as_ref().transpose(), f.as_ref());
        let mut rng = Pcg64::seed_from_u64(2);
        let RitzBlock { q, u, .. } =
            ritz(|q, _| matmul(g.as_ref(), q), a, b, None, 2, false, &mut rng)?;
        // The fit saw 60 of the 80 lights (every even one, and the odd ones below 40); the
        // next fit sees all of them.
        let mut support: Vec<usize> = (0..a).map(|i| i * 2 % l + i * 2 / l).collect();
        support.sort_unstable();
        let grown: Vec<usize> = (0..l).collect();
        let w = Warm {
            q: q.clone(),
            u: u.clone(),
            support: support.clone(),
            n: 10,
            orthonormal: true,
        };
        let v = matmul(q.as_ref(), u.as_ref());
        let on_grown =
            |m: MatRef<'_, f64>| gather_rows(scatter_rows(m, &support, l).as_ref(), &grown);
        // Fewer columns than the fit: the leading Ritz vectors themselves.
        let lead = w.start(8, &grown, l);
        let want = on_grown(v.as_ref().subcols(0, 8));
        assert!((&lead - &want).norm_max() < 1e-14);
        // All of it: `Q`, whose span is that of `Q U` (equal projectors), and zero on the lights
        // the fit did not see.
        let all = w.start(b + 5, &grown, l);
        assert_eq!(all.ncols(), b);
        let va = on_grown(v.as_ref());
        let p1 = matmul(all.as_ref(), all.as_ref().transpose());
        let p2 = matmul(va.as_ref(), va.as_ref().transpose());
        assert!((&p1 - &p2).norm_max() < 1e-12);
        for (i, &light) in grown.iter().enumerate() {
            if !support.contains(&light) {
                assert_eq!(all.row(i).norm_max(), 0.0, "light {light}");
            }
        }
        // The next fit from either start: the same Ritz values to rounding.
        let g2 = {
            let big = gather_rows(
                scatter_rows(f.as_ref().transpose(), &support, l).as_ref(),
                &grown,
            );
            matmul(big.as_ref(), big.as_ref().transpose())
        };
        let next = |start: MatRef<'_, f64>| {
            let mut rng = Pcg64::seed_from_u64(3);
            ritz(
                |q, _| matmul(g2.as_ref(), q),
                l,
                b + 5,
                Some(start),
                2,
                false,
                &mut rng,
            )
        };
        let l1 = next(all.as_ref())?.lambda;
        let l2 = next(va.as_ref())?.lambda;
        for (x, y) in l1.iter().zip(&l2) {
            assert!((x - y).abs() <= 1e-10 * l1[0], "{x} against {y}");
        }
        assert_eq!(w.vectors(3).ncols(), 3);
        Ok(())
    }

    /// `m × n` with singular values from 1 down to `1/kappa` (geometric), random singular
    /// vectors.
    fn conditioned(m: usize, n: usize, kappa: f64, seed: u64) -> Mat<f64> {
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

    /// The subspace iteration with its power steps in f32 ([`Op32`]) against the same
    /// iteration in f64 and the exact eigenvalues, on the Gram of non-negative rows (transport)
    /// whose spectrum falls over 10¹⁰, at scales 1, 10⁻³⁰ and 10³⁰, with fewer columns than
    /// the rank (so that convergence matters): with the first step in f32 the leading
    /// energies the Ritz vectors capture stay within 10⁻¹¹ of the total of the f64 route's,
    /// with both steps within 10⁻⁸ (the bound [`F32_LAST_STEP_MIN_BUDGET`] relies on), and with
    /// the Rayleigh–Ritz product in f32 as well within 10⁻⁷ (the route of the default
    /// tolerance, see [`F32_LAST_STEP_MIN_BUDGET`]); every route with
    /// that product in f64 gives at most the exact energies (a Rayleigh–Ritz step on any
    /// subspace gives lower bounds), and the counts for an energy fraction are the same on
    /// every route. The f32 operator built from a lower triangle alone is the same, bit for
    /// bit, as the one built from the symmetric matrix.
    #[test]
    fn f32_power_steps_find_the_f64_ritz_values() -> Result<(), CompressError> {
        let (l, b) = (300, 90);
        let (coef, pat) = falling_rows(l);
        let f = matmul(coef.as_ref(), pat.as_ref());
        let exact = {
            let g = matmul(f.as_ref().transpose(), f.as_ref());
            crate::linalg::descending_eigenvalues(g.as_ref(), "test")?
        };
        for scale in [1.0, 1e-30, 1e30] {
            let g = matmul(f.as_ref().transpose(), f.as_ref()) * faer::Scale(scale * scale);
            let g32 = Op32::from_lower(g.as_ref(), Vec::new());
            let lower = Mat::from_fn(l, l, |i, j| if i >= j { g[(i, j)] } else { f64::NAN });
            let from_lower = Op32::from_lower(lower.as_ref(), vec![f32::NAN; 3 * l * l]);
            assert_eq!(from_lower.unscale, g32.unscale);
            assert_eq!(from_lower.a().nrows(), l);
            assert!((0..l).all(|j| {
                (0..l).all(|i| from_lower.a()[(i, j)].to_bits() == g32.a()[(i, j)].to_bits())
            }));
            // The entries: scaled by a power of two, rounded, below 2⁻⁶⁰ zero.
            assert!((0..l).all(|j| (0..l).all(|i| {
                let x = g[(i, j)] / g32.unscale;
                g32.a()[(i, j)]
                    == if x.abs() < 2f64.powi(-60) {
                        0.0
                    } else {
                        x as f32
                    }
            })));
            let mut routes = Vec::new();
            // 0, 1 or 2 power steps in f32 with the Rayleigh–Ritz product in f64, then all
            // three products in f32.
            for fast in [0, 1, 2, 3] {
                let mut rng = Pcg64::seed_from_u64(5);
                let lambda = ritz(
                    |q, step| match step {
                        Some(k) if k < fast => g32.apply(q),
                        None if fast == 3 => g32.apply(q),
                        _ => matmul(g.as_ref(), q),
                    },
                    l,
                    b,
                    None,
                    2,
                    false,
                    &mut rng,
                )?
                .lambda;
                routes.push(lambda);
            }
            let total: f64 = exact.iter().sum::<f64>() * scale * scale;
            for n in [10, 30, 60] {
                let ex: f64 = exact[..n].iter().sum::<f64>() * scale * scale;
                let e: Vec<f64> = routes.iter().map(|r| r[..n].iter().sum()).collect();
                for (i, bound) in [(1, 1e-11), (2, 1e-8), (3, 1e-7)] {
                    assert!(
                        (e[0] - e[i]).abs() <= bound * total,
                        "scale {scale:e}, n {n}, {i} f32 products: {:e} against {:e}",
                        e[i],
                        e[0]
                    );
                }
                // With the Rayleigh–Ritz product in f64 the Ritz values are the energies the
                // vectors capture, so they sum to at most the top eigenvalues.
                assert!(e[..3].iter().all(|&e| e <= ex * (1.0 + 1e-12)));
            }
            for energy in [0.99, 1.0 - 1e-4, 1.0 - 1e-6] {
                let n: Vec<_> = routes
                    .iter()
                    .map(|r| count_for_energy(r, total, energy, false))
                    .collect();
                assert!(n[0].is_some() && n[1..].iter().all(|&m| m == n[0]), "{n:?}");
            }
        }
        Ok(())
    }

    /// 900 rows on `l` lights mixing 200 non-negative light patterns with random weights whose
    /// scale falls geometrically to 10⁻⁵ (eigenvalues to about 10⁻¹⁰ of the largest): the
    /// weights (`900 × 200`) and the patterns (`200 × l`).
    fn falling_rows(l: usize) -> (Mat<f64>, Mat<f64>) {
        let (rows, k) = (900, 200);
        let mut rng = Pcg64::seed_from_u64(11);
        let pat = Mat::from_fn(k, l, |_, _| rng.random_range(0.0..1.0f64).powi(3));
        let coef = Mat::from_fn(rows, k, |_, j| {
            rng.random_range(0.0..1.0f64) * 10f64.powf(-5.0 * j as f64 / (k - 1) as f64)
        });
        (coef, pat)
    }

    /// The Nyström step ([`nystrom_block`]) against the Rayleigh–Ritz one on the same
    /// subspace iteration, with the power steps in f32 as in the default route, on the Gram of
    /// non-negative rows whose spectrum falls over 10¹⁰ (at scales 1, 10⁻³⁰ and 10³⁰) and on
    /// a rank-deficient one (rank 20, 40 columns, where `Q₁ᵀ A Q₁` is singular but for the
    /// shift): it makes one operator product fewer, its basis is orthonormal, its values are
    /// non-negative and, up to the f32 products' rounding (10⁻⁷ of the total), at most the
    /// energies its vectors capture of the exact operator, so that an `N` chosen on them is
    /// never short; and it needs at most 2 % more vectors than the Rayleigh–Ritz values for an
    /// energy fraction.
    #[test]
    fn the_nystrom_step_bounds_the_captured_energies_from_below() -> Result<(), CompressError> {
        let (l, b) = (300, 90);
        let (coef, pat) = falling_rows(l);
        let full = matmul(coef.as_ref(), pat.as_ref());
        let low = matmul(coef.as_ref().subcols(0, 20), pat.as_ref().subrows(0, 20));
        let cases = [
            (&full * faer::Scale(1e-30), b, 1e-30),
            (&full * faer::Scale(1e30), b, 1e30),
            (full, b, 1.0),
            (low, 40, 1.0),
        ];
        for (f, b, scale) in cases {
            let g = matmul(f.as_ref().transpose(), f.as_ref());
            let g32 = Op32::from_lower(g.as_ref(), Vec::new());
            let run = |nystrom: bool| {
                let mut rng = Pcg64::seed_from_u64(5);
                ritz(|q, _| g32.apply(q), l, b, None, 2, nystrom, &mut rng)
            };
            let rr = run(false)?;
            let ny = run(true)?;
            assert_eq!((rr.products, ny.products), (3, 2));
            let v = matmul(ny.q.as_ref(), ny.u.as_ref());
            let gram = matmul(v.as_ref().transpose(), v.as_ref());
            let dev = (&gram - Mat::<f64>::identity(b, b)).norm_max();
            let limit = if ny.orthonormal {
                1e-10
            } else {
                10.0 * NYSTROM_ORTH_MAX
            };
            assert!(dev < limit, "scale {scale:e}: {dev:e}");
            let captured = matmul(
                v.as_ref().transpose(),
                matmul(g.as_ref(), v.as_ref()).as_ref(),
            );
            let total: f64 = (0..l).map(|i| g[(i, i)]).sum();
            assert!(ny.lambda.iter().all(|&x| x >= 0.0));
            let mut sum = (0.0, 0.0);
            for (i, &x) in ny.lambda.iter().enumerate() {
                sum.0 += x;
                sum.1 += captured[(i, i)];
                assert!(
                    sum.0 <= sum.1 + 1e-7 * total,
                    "scale {scale:e}, {i}: {sum:?}"
                );
            }
            for energy in [0.99, 0.999, 1.0 - 1e-4] {
                let n_rr = count_for_energy(&rr.lambda, total, energy, false);
                let n_ny = count_for_energy(&ny.lambda, total, energy, false);
                let (Some(n_rr), Some(n_ny)) = (n_rr, n_ny) else {
                    panic!("scale {scale:e}, energy {energy}: {n_rr:?} {n_ny:?}");
                };
                assert!(
                    n_ny as f64 <= (n_rr as f64 * 1.02).ceil(),
                    "scale {scale:e}, energy {energy}: {n_ny} against {n_rr}"
                );
            }
        }
        Ok(())
    }

    /// The f32 Gram products against the f64 Gram of the same f32 rows: non-negative rows
    /// (transport) to ~1e-6 of each entry over several partial sums, signed ones to ~1e-6 of
    /// the largest entry; the upper triangle and the positions no column maps to are left
    /// alone, whether the columns land on consecutive positions or spread out.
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

    #[test]
    fn f32_gram_products_match_the_f64_gram() {
        let mut rng = Pcg64::seed_from_u64(7);
        for (signed, spread) in [(false, false), (true, false), (false, true)] {
            let (rows, w) = (3 * GRAM_F32_ROWS + 37, 61);
            let f: Vec<f32> = (0..rows * w)
                .map(|_| {
                    // Entries spanning 10⁶, a third of them zero (shadowed lights).
                    let x: f64 = rng.random_range(0.0..1.0);
                    let v = if x < 0.33 { 0.0 } else { 10f64.powf(-6.0 * x) };
                    let v = if signed && rng.random_bool(0.5) {
                        -v
                    } else {
                        v
                    };
                    v as f32
                })
                .collect();
            let f32m = MatRef::from_row_major_slice(&f, rows, w);
            let f64m = Mat::from_fn(rows, w, |i, j| f[i * w + j] as f64);
            let exact = matmul(f64m.transpose(), f64m.as_ref());
            // Spread: column k of the rows at position 3k + 1 of a larger Gram.
            let (size, at): (usize, Vec<usize>) = if spread {
                (3 * w + 2, (0..w).map(|k| 3 * k + 1).collect())
            } else {
                (w, (0..w).collect())
            };
            let mut g = Mat::<f64>::from_fn(size, size, |i, j| if i < j { 7.0 } else { 0.0 });
            // Stale contents (NaN) must not matter: only the lower triangle is read, once written.
            let mut scratch = vec![f32::NAN; w * w + 3];
            add_gram_f32(g.as_mut(), f32m, 1.0, &at, &mut scratch);
            for c in 0..size {
                for i in 0..size {
                    if i < c {
                        assert_eq!(g[(i, c)], 7.0, "upper triangle touched");
                    } else if !at.contains(&i) || !at.contains(&c) {
                        assert_eq!(g[(i, c)], 0.0, "({i}, {c}) is no column's position");
                    }
                }
            }
            let largest = (0..w).map(|i| exact[(i, i)]).fold(0.0, f64::max);
            for j in 0..w {
                for i in j..w {
                    let got = g[(at[i], at[j])];
                    let err = (got - exact[(i, j)]).abs();
                    let scale = if signed { largest } else { exact[(i, j)] };
                    assert!(
                        err <= 2e-6 * scale + 1e-300,
                        "({i}, {j}): {got} against {} (signed {signed}, spread {spread})",
                        exact[(i, j)]
                    );
                }
            }
        }
    }

    fn orthogonality(q: MatRef<'_, f64>) -> f64 {
        let g = matmul(q.transpose(), q);
        let mut e = 0.0f64;
        for i in 0..g.nrows() {
            for j in 0..g.ncols() {
                e = e.max((g[(i, j)] - f64::from(u8::from(i == j))).abs());
            }
        }
        e
    }

    /// A Cholesky QR told to stop once one pass is within `t` of orthonormal
    /// ([`orthogonality_probe`], as the Nyström step does): after one pass on a block with
    /// κ = 10² (orthogonal to ~10⁻¹²), both passes on κ = 3·10⁶ (one leaves ~10⁻⁴), `Q R = A` to
    /// rounding either way; the probe is within a factor 10 below the largest entry of
    /// `QᵀQ − I` and never above its 2-norm; and the N columns a used basis takes are made
    /// orthonormal to rounding by one more pass ([`BasisCache::basis`]).
    #[test]
    fn a_cholesky_qr_stops_at_the_first_pass_that_is_orthonormal_enough() {
        for (kappa, passes) in [(1e2, 1), (3e6, 2)] {
            let a = conditioned(600, 80, kappa, 4);
            let (q, r, made, probe) =
                chol_qr_r(a.clone(), 2, true, Some(NYSTROM_ORTH_MAX)).unwrap();
            assert_eq!(
                (made, probe.is_some()),
                (passes, passes == 1),
                "κ {kappa:e}"
            );
            assert!(
                (matmul(q.as_ref(), r.as_ref()) - &a).norm_max() < 1e-13,
                "κ {kappa:e}"
            );
            let one = chol_qr(a.as_ref(), 1).unwrap();
            let (dev, probe) = (
                orthogonality(one.as_ref()),
                orthogonality_probe(one.as_ref()),
            );
            let g = matmul(one.as_ref().transpose(), one.as_ref()) - Mat::<f64>::identity(80, 80);
            let two_norm = g.singular_values().unwrap()[0];
            assert!(
                probe <= two_norm * (1.0 + 1e-6) && probe >= dev / 10.0,
                "{probe:e} {dev:e}"
            );
            if passes == 1 {
                assert!(dev < 1e-10 && orthogonality(q.as_ref()) < 1e-10);
            } else {
                assert!(dev > NYSTROM_ORTH_MAX, "{dev:e}");
                assert!(orthogonality(q.as_ref()) < 1e-13);
            }
            let v = chol_qr(one.as_ref().subcols(0, 50), 1).unwrap();
            assert!(orthogonality(v.as_ref()) < 1e-13, "κ {kappa:e}");
        }
    }

    /// Up to κ = 10⁶ two Cholesky passes give Householder's Q (same signs) to rounding; one
    /// pass is a well-conditioned basis of the same span.
    #[test]
    fn cholesky_qr_matches_householder_where_it_is_used() {
        for kappa in [1.0, 1e3, 1e6] {
            let a = conditioned(400, 60, kappa, 3);
            let q2 = chol_qr(a.as_ref(), 2).expect("CholQR2 runs at this conditioning");
            assert!(orthogonality(q2.as_ref()) < 1e-13, "κ {kappa}");
            let h = householder_q(a.as_ref());
            let d = (&q2 - &h).norm_max();
            assert!(
                d < 1e-9 * kappa.max(1.0),
                "κ {kappa}: differs from Householder by {d}"
            );
            let q1 = chol_qr(a.as_ref(), 1).expect("one pass");
            assert!(orthogonality(q1.as_ref()) < 1e-15 * kappa * kappa + 1e-13);
            // Same span: projecting A on it loses nothing.
            let o = orthonormalise(q1.as_ref());
            let r = &a
                - matmul(
                    o.as_ref(),
                    matmul(o.as_ref().transpose(), a.as_ref()).as_ref(),
                );
            assert!(
                r.norm_max() < 1e-12,
                "κ {kappa}: span lost {}",
                r.norm_max()
            );
        }
    }

    /// The held-out loss estimate through f32 products agrees with the f64 one to 10⁻⁴ of
    /// itself where it is taken (a low-rank scene with noise, its loss well above
    /// [`HOLD_F32_MIN_LOSS`]), and an exact low-rank fit, whose loss the f32 products could not
    /// resolve, is estimated in f64: zero to rounding.
    #[test]
    fn the_f32_held_out_loss_estimate_matches_the_f64_one() {
        let (w, h, l) = (48usize, 48usize, 64usize);
        let scene = |noise: f32, seed: u64| {
            let mut rng = Pcg64::seed_from_u64(seed);
            let basis: Vec<Vec<f32>> = (0..4)
                .map(|_| (0..l).map(|_| rng.random_range(0.0..1.0)).collect())
                .collect();
            let t: Vec<f32> = (0..w * h)
                .flat_map(|p| {
                    let c: Vec<f32> = (0..4)
                        .map(|k| ((p * (k + 3)) % 11) as f32 / 11.0 + 0.1)
                        .collect();
                    let row: Vec<f32> = (0..l)
                        .map(|j| {
                            let v: f32 = (0..4).map(|k| c[k] * basis[k][j]).sum();
                            v * (1.0 + noise * rng.random_range(-1.0f32..1.0))
                        })
                        .collect();
                    row
                })
                .collect();
            crate::DenseSource {
                width: w,
                height: h,
                lights: l,
                t,
                mask: Vec::new(),
            }
        };
        let active: Vec<u32> = (0..(w * h) as u32).collect();
        for (noise, lossy) in [(0.1f32, true), (0.0, false)] {
            let src = scene(noise, 9);
            let mut c = BasisCache::new(&active, l, 5);
            let energy = if lossy { 0.999 } else { 0.99999 };
            let b = global_basis(&mut c, &src, 2200, energy, true, &|_, _| {}, &|_| true)
                .expect("basis");
            assert!(b.held_out);
            let loss2 = |x: Mat<f64>| crate::rows::global_loss2(c.norm2_hold, x.as_ref(), &b.gram);
            let l64 = loss2(c.hold_times(&b.support, b.v_support.as_ref()));
            let l32 = loss2(c.hold_times_f32(&b.support, b.v_support.as_ref()));
            let est = b.loss2_est * c.hold_rows as f64 / active.len() as f64;
            eprintln!(
                "noise {noise}: N {}, held-out loss² {l64:.6e} (f64) {l32:.6e} (f32) of ‖H‖² {:.6e}",
                b.n(),
                c.norm2_hold
            );
            if lossy {
                assert!(l64 > HOLD_F32_MIN_LOSS * c.norm2_hold, "{l64}");
                assert!((l32 - l64).abs() <= 1e-4 * l64, "{l32} against {l64}");
                assert!(
                    (est - l32).abs() <= 1e-12 * l32,
                    "{est} is not the f32 estimate"
                );
            } else {
                // The rows' own f32 rounding; the f32 products would say thousands of times more.
                assert!(l64 <= 1e-9 * c.norm2_hold, "{l64}");
                assert!(l32 > 100.0 * l64, "{l32}");
                assert!((est - l64).abs() <= 1e-12 * l64, "{est} is not the f64 one");
            }
        }
    }

    /// A `w × h` source with `l` lights, every pixel active, entry `(pixel, light)` from `f`
    /// in row-major order.
    fn dense(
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

    /// With every sampled row in the operator, the f32 image of the fitted rows' Gram plus the
    /// held-out rows' `HᵀH` ([`Op32::add_held_out`]) is the f32 image of the whole sample's Gram:
    /// rows spanning 10⁶ in scale, some lights dark in one batch and lit in another.
    #[test]
    fn the_held_out_rows_join_the_f32_operator() {
        let (w, h, l) = (40usize, 40usize, 24usize);
        let mut rng = Pcg64::seed_from_u64(21);
        let src = dense(w, h, l, |p, j| {
            if p < 900 && j % 7 == 3 {
                return 0.0;
            }
            let scale = if p % 13 == 0 { 1e-6 } else { 1.0 };
            scale * rng.random_range(0.0f32..1.0)
        });
        let t = &src.t;
        let active: Vec<u32> = (0..(w * h) as u32).collect();
        let mut c = BasisCache::new(&active, l, 3);
        c.grow_to(&src, w * h, &|_, _| {}).expect("rows");
        assert!(c.hold_rows > 0);
        let support = c.support();
        let Fit::Gram(g) = &c.fit else {
            panic!("the Gram route")
        };
        let mut op = Op32::from_lower(g.as_ref(), Vec::new());
        op.add_held_out(&c.kept, &positions(&support, l));
        let n = support.len();
        let mut want = Mat::<f64>::zeros(n, n);
        for row in t.chunks_exact(l) {
            for (a, &ja) in support.iter().enumerate() {
                for (b, &jb) in support.iter().enumerate() {
                    want[(a, b)] += row[ja] as f64 * row[jb] as f64;
                }
            }
        }
        let big = want.norm_max();
        let mut worst = 0.0f64;
        for j in 0..n {
            for i in 0..n {
                let got = op.data[j * n + i] as f64 * op.unscale;
                worst = worst.max((got - want[(i, j)]).abs());
            }
        }
        assert!(worst <= 1e-6 * big, "worst {worst:e} of {big:e}");
    }

    /// The Gram's growth to newly lit lights moves every old entry of the lower triangle to
    /// its new position and zeroes the new lights' rows and columns, whether it fits the
    /// reserved room (moved in place) or not (reserved anew): new lights before, between and
    /// after the old ones, from an empty Gram, and past the room.
    #[test]
    fn the_gram_grows_to_new_lights_in_place() {
        let lower = |g: &Mat<f64>| -> Vec<f64> {
            (0..g.ncols())
                .flat_map(|j| (j..g.nrows()).map(move |i| (i, j)))
                .map(|(i, j)| g[(i, j)])
                .collect()
        };
        let mut rng = Pcg64::seed_from_u64(5);
        let mut g = Mat::<f64>::zeros(0, 0);
        let mut want = Mat::<f64>::zeros(0, 0);
        // Old positions in the new support, for growths 0 → 40 (room for 42) → 42 (in place,
        // new lights first and in the middle) → 45 (room for 47) → 47 (in place, new lights
        // last) → 94 (new room, every other light new).
        let steps: [(usize, Vec<usize>); 5] = [
            (40, Vec::new()),
            (42, (0..40).map(|i| i + 1 + usize::from(i >= 20)).collect()),
            (45, (0..42).map(|i| i + usize::from(i >= 10) * 3).collect()),
            (47, (0..45).collect()),
            (94, (0..47).map(|i| 2 * i).collect()),
        ];
        for (new, at) in steps {
            grow_lower(&mut g, &at, new, 100);
            let mut w = Mat::<f64>::zeros(new, new);
            for (jo, &jn) in at.iter().enumerate() {
                for (io, &i) in at.iter().enumerate().skip(jo) {
                    w[(i, jn)] = want[(io, jo)];
                }
            }
            assert_eq!(lower(&g), lower(&w), "growing to {new}");
            // New entries for the next step, on the whole lower triangle.
            for j in 0..new {
                for i in j..new {
                    let v: f64 = rng.random_range(-1.0..1.0);
                    g[(i, j)] += v;
                    w[(i, j)] += v;
                }
            }
            want = w;
        }
    }

    /// Past its cap the cache keeps only the held-out rows: the others are not served (the
    /// tile pass traces them again), and the basis is the same bits as with every row kept.
    #[test]
    fn the_row_cache_stops_at_its_cap_and_changes_nothing_else() {
        let (w, h, l) = (48usize, 48usize, 24usize);
        let mut rng = Pcg64::seed_from_u64(11);
        let src = dense(w, h, l, |p, j| {
            ((p % 7) as f32 * 0.3 + (j as f32 * 0.1).sin()) * (1.0 + rng.random_range(0.0..0.01))
        });
        let active: Vec<u32> = (0..(w * h) as u32).collect();
        let fit = |cap: usize| {
            let mut c = BasisCache::new(&active, l, 5);
            c.row_cache_max = cap;
            let b = global_basis(&mut c, &src, 2200, 0.999, true, &|_, _| {}, &|_| true)
                .expect("basis");
            (c, b)
        };
        let (all, b_all) = fit(usize::MAX);
        // Room for the first batch of 2048 rows only: the second (152 more, so that the loss is
        // estimated on held-out rows) keeps its held-out fifth.
        let (capped, b_capped) = fit(4 * 2048 * l);
        assert_eq!(b_all.v, b_capped.v, "the cap changed the basis");
        assert_eq!(b_all.loss2_est, b_capped.loss2_est);
        assert!(b_all.held_out);
        assert_eq!(all.kept_at.len(), all.sample.len());
        assert!(capped.kept_at.len() < capped.sample.len());
        let mut row = vec![0.0f32; l];
        let (mut served, mut refused) = (0, 0);
        for &p in &capped.sample {
            if capped.kept_row(p, &mut row) {
                let want = &src.t[p as usize * l..(p as usize + 1) * l];
                assert_eq!(row.as_slice(), want, "pixel {p}");
                served += 1;
            } else {
                refused += 1;
            }
        }
        assert_eq!(served, capped.kept_at.len());
        assert!(
            refused > 0 && served > 0,
            "{served} served, {refused} refused"
        );
        // Every row of the first batch, the held-out ones of the second.
        let second = (2048..capped.sample.len())
            .filter(|k| k % HOLD == HOLD - 1)
            .count();
        assert_eq!(capped.kept_at.len(), 2048 + second);
        assert!(capped.kept_bytes <= 4 * (2048 + second) * l);
    }

    /// Past κ ≈ 10⁷, and on rank-deficient blocks, Cholesky QR declines and the Householder
    /// fallback still returns orthonormal columns.
    #[test]
    fn ill_conditioned_and_rank_deficient_blocks_fall_back_to_householder() {
        let rank_one = Mat::from_fn(300, 40, |i, j| (i as f64 + 1.0) * (j as f64 - 7.5));
        let zero = Mat::<f64>::zeros(300, 40);
        for (name, a) in [
            ("κ 1e10", conditioned(300, 40, 1e10, 5)),
            ("rank one", rank_one),
            ("zero", zero),
        ] {
            assert!(chol_qr(a.as_ref(), 2).is_none(), "{name}: Cholesky QR ran");
            assert!(chol_qr(a.as_ref(), 1).is_none(), "{name}: one pass ran");
            let q = orthonormalise(a.as_ref());
            assert!(q.norm_max().is_finite());
            assert!(orthogonality(q.as_ref()) < 1e-12, "{name}");
        }
    }

    /// A cached row served on the basis support ([`CachedRows::rows_on_support`]) is the
    /// full row gathered, and its squared norm is [`sum_squares`] of the full row to the bit:
    /// for lit runs that start and end anywhere among the eight lanes and in the tail past the
    /// last multiple of eight (`l = 75`), entries from 10⁻²⁰ to 10¹⁰, lights the support
    /// lacks and support lights no row reaches; rows the sample did not take come from the
    /// source, as they are.
    #[test]
    fn rows_on_the_support_are_the_full_rows_gathered_to_the_bit() {
        let (w, h, l) = (8usize, 6usize, 75usize);
        let mut rng = Pcg64::seed_from_u64(8);
        let lit = |p: usize, j: usize| match j {
            3..9 | 13..=39 | 71..75 => true,
            41..43 => p.is_multiple_of(3),
            60..66 => p % 2 == 1,
            _ => false,
        };
        let src = dense(w, h, l, |p, j| {
            if !lit(p, j) {
                return 0.0;
            }
            let e = rng.random_range(-20.0f32..10.0);
            rng.random_range(0.5f32..1.0) * 10f32.powf(e)
        });
        let active: Vec<u32> = (0..(w * h) as u32).collect();
        let mut c = BasisCache::new(&active, l, 3);
        c.grow_to(&src, 20, &|_, _| {}).expect("rows");
        let cached = c.kept_at.len();
        assert!(cached > 0 && cached < w * h, "{cached} rows cached");
        let rows = CachedRows {
            inner: &src,
            cache: Some(&c),
            stash: Default::default(),
        };
        // Lights 41 and 42 are off the support; 50–55 are on it but lit by no row.
        let support: Vec<usize> = (0..l).filter(|j| !(41..43).contains(j)).collect();
        let runs = index_runs(&support);
        let s = support.len();
        let mut t = vec![0.0f32; w * h * s];
        let mut norm2 = Vec::new();
        let mut buf = Vec::new();
        rows.rows_on_support(&active, &runs, &mut t, &mut norm2, &mut buf)
            .expect("rows");
        for (p, (got, &n2)) in t.chunks_exact(s).zip(&norm2).enumerate() {
            let full = &src.t[p * l..(p + 1) * l];
            let want: Vec<f32> = support.iter().map(|&j| full[j]).collect();
            assert_eq!(got, want.as_slice(), "pixel {p}");
            assert_eq!(n2.to_bits(), sum_squares(full).to_bits(), "pixel {p}");
        }
    }
}
