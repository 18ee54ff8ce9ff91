//! The global light basis `V_g` (docs/design.md §5.1, paper §4.1 and §5.1): the leading
//! eigenvectors of the light Gram `FᵀF` of a stratified random sample `F` of transport rows.
//!
//! A [`BasisCache`] lives for one [`crate::compress`] call and keeps what a larger sample
//! builds on: the nested sample ([`sample`]), every sampled row as f32 (served to the pass over
//! the tiles by [`crate::row_cache`]), the light Gram of the fitted rows on the lit lights
//! ([`gram`]) and the last Ritz basis ([`ritz`]), so that growing the sample only fetches and
//! adds the new rows. `N` keeps the fraction `energy` of the fitted rows' energy (paper §5.1:
//! "the number of eigenvectors needed to capture most of the total energy"); under the default
//! energy every [`sample::HOLD`]-th sampled row is held out of the fit, and the global loss of
//! the basis is estimated on those rows ([`holdout`]).

mod batch;
pub(crate) mod gram;
mod holdout;
mod operator;
pub(crate) mod ritz;
pub(crate) mod sample;

use std::time::Instant;

use faer::{Mat, MatRef};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::dense::{gather_rows, scatter_rows, to_f32_rows};
use crate::fetch::fetch_rows;
use crate::global_loss::BasisGram;
use crate::report::{BasisFlops, BasisSeconds};
use crate::runs::index_runs;
use crate::{CompressError, TransportSource};
use batch::{column_maxima, split_batch};
use gram::{LightGram, positions};
use operator::GramF32;
use ritz::{RitzBlock, Warm, count_for_energy, ritz};
use sample::{Batch, SampleRows, Strata};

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
    /// [`fit`] was told the basis does not need one.
    pub loss2_est: f64,
    /// `[sample rows, N]` for every sample size evaluated (0: no N met the target).
    pub n_by_sample: Vec<[usize; 2]>,
    /// Whether the loss was estimated on held-out rows.
    pub held_out: bool,
    /// The lights whose row of `v` is not zero (ascending), and `v` restricted to them
    /// (`support.len() × N`): `T V = T[:, support] V[support, :]` exactly.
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

    /// `N`.
    pub(crate) fn n(&self) -> usize {
        self.v.ncols()
    }

    /// Row-major f32 copy for the model (`basis[j·N + k]`).
    pub(crate) fn to_f32(&self) -> Vec<f32> {
        to_f32_rows(self.v.as_ref(), self.n())
    }
}

/// Bytes of sampled rows the cache keeps for the tile pass (f32, on the lights each batch
/// reaches). Past it only the held-out rows are kept, and the tile pass traces the other
/// sampled rows again.
pub const ROW_CACHE_MAX_BYTES: usize = 2 << 30;

/// Largest light count whose `l × l` Gram matrix is kept (f64: 512 MiB at 8192).
pub const LIGHT_GRAM_MAX: usize = 8192;

/// Rows fetched per source call while sampling: also the inner dimension of each Gram
/// update, whose f32 product runs nearer its peak with more rows (`stages` bench,
/// `basis_gram`).
pub(crate) const BATCH: usize = 2048;

/// Power steps of a subspace iteration: two with `b ≈ 1.25 N` columns find as good a basis as
/// one step with twice the columns, for two thirds of the products (`stages` bench,
/// `basis_eigen`).
const POWER_STEPS: usize = 2;

/// The largest sample a subspace iteration starts cold on (see [`fit`]).
pub(crate) const COLD_SAMPLE: usize = 4096;

/// Expected growth of N per doubling of the sample before two attempts have measured it, and
/// the least growth per doubling assumed after: a warm block too narrow for the new N is
/// redone twice as wide.
const WARM_GROWTH: f64 = 1.35;
const WARM_GROWTH_MIN: f64 = 1.1;

/// The subspace iteration runs on the f32 image of the light Gram ([`GramF32`]) where the
/// energy the basis leaves to the tail, `1 − energy`, is at least this, and in f64 below it.
/// f32 products run at twice the f64 rate (`stages` bench, `basis_eigen`), but their
/// rounding loses the directions whose eigenvalues are below ~10⁻⁶ of the largest, up to 10⁻⁷
/// of the total energy (`ritz::tests`): at this floor that is 10⁻³ of the tail, and the
/// default tolerance 0.05 leaves 1.25·10⁻³. The Ritz values only choose N: every loss the
/// model reports is computed from the rows.
const F32_OPERATOR_MIN_TAIL: f64 = 1e-4;

/// What one compression keeps of its global-basis sample across sample growths and retries.
pub(crate) struct BasisCache {
    lights: usize,
    /// Draws the sample and seeds each subspace iteration.
    rng: Pcg64,
    strata: Strata,
    /// Sampled pixels, in sampling order.
    sample: Vec<u32>,
    rows: SampleRows,
    gram: LightGram,
    /// The last Ritz basis (warm start) and the N chosen with it.
    warm: Option<Warm>,
    /// `[sample rows, N]` of every fit.
    history: Vec<[usize; 2]>,
    /// Time split.
    pub seconds: BasisSeconds,
    /// Work split.
    pub flops: BasisFlops,
}

/// The operator of one subspace iteration.
enum Operator {
    /// The light Gram's f32 image, with the held-out rows' Gram added where they are in it.
    F32(GramF32),
    /// The light Gram in f64 (`None`: through the fitted rows), with the held-out rows applied
    /// through their rows where they are in it.
    F64(Option<Mat<f64>>),
}

impl BasisCache {
    /// An empty cache for the active pixels of a source with `lights` lights.
    pub(crate) fn new(active: &[u32], lights: usize, seed: u64) -> BasisCache {
        BasisCache {
            lights,
            rng: Pcg64::seed_from_u64(seed),
            strata: Strata::new(active),
            sample: Vec::new(),
            rows: SampleRows::new(ROW_CACHE_MAX_BYTES),
            gram: LightGram::new(lights, LIGHT_GRAM_MAX),
            warm: None,
            history: Vec::new(),
            seconds: BasisSeconds::default(),
            flops: BasisFlops::default(),
        }
    }

    /// Rows sampled so far.
    pub(crate) fn sample_len(&self) -> usize {
        self.sample.len()
    }

    /// The sampled rows.
    pub(crate) fn rows(&self) -> &SampleRows {
        &self.rows
    }

    /// Grows the nested stratified sample to at least `target` rows (all active rows when
    /// `target ≥ P`), fetching and adding the new rows in batches of [`BATCH`].
    pub(crate) fn grow_to(
        &mut self,
        source: &dyn TransportSource,
        target: usize,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(), CompressError> {
        let pixels = self.strata.grow(self.sample.len(), target, &mut self.rng);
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
        let rows = fetch_rows(source, pixels)?;
        self.seconds.rows += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let base = self.sample.len();
        let (fit_idx, hold_idx): (Vec<usize>, Vec<usize>) =
            (0..pixels.len()).partition(|i| !sample::held_out(base + i));
        self.sample.extend_from_slice(pixels);
        // The lights this batch reaches: the Gram update is computed on them alone and
        // scattered (exact: the other columns are zero).
        let col_max = column_maxima(&rows, l);
        self.rows.max_abs = col_max.iter().fold(self.rows.max_abs, |m, &x| m.max(x));
        let cols: Vec<usize> = (0..l).filter(|&j| col_max[j] != 0.0).collect();
        let a = cols.len();
        self.gram.reach(&cols);
        // The batch on its own columns in f32 for the Gram (`fa`, the fitted rows only), scaled
        // by a power of two (exact) to a largest entry in [½, 1), with the entries below
        // F32_FLOOR of it set to zero so that every product is a normal f32. This only shapes
        // the basis: the losses are computed from the rows themselves.
        let gram_rows = self.gram.is_gram() && !fit_idx.is_empty() && a > 0;
        let batch_max = cols.iter().fold(0.0f32, |m, &j| m.max(col_max[j]));
        // (Clamped so that the scale stays a normal f32 for any batch.)
        let exponent = (batch_max.log2().floor() as i32 + 1).clamp(-100, 100);
        let scale = 2f32.powi(-exponent);
        let col_runs = index_runs(&cols);
        let (data, fa, row_norm2) =
            split_batch(&rows, l, &col_runs, a, &fit_idx, gram_rows.then_some(scale));
        // The rows' squared norms summed in row order (the same bits on any pool).
        let norm2 = |idx: &[usize]| -> f64 { idx.iter().map(|&i| row_norm2[i]).sum() };
        self.rows.norm2_fit += norm2(&fit_idx);
        self.rows.norm2_hold += norm2(&hold_idx);
        self.rows.fit_rows += fit_idx.len();
        self.rows.hold_rows += hold_idx.len();
        if gram_rows {
            let unscale = 1.0 / (scale as f64 * scale as f64);
            let fa = MatRef::from_row_major_slice(&fa, fit_idx.len(), a);
            self.gram.add_scaled(fa, &cols, unscale);
            self.flops.gram += (fit_idx.len() * a * a) as f64;
        } else if !self.gram.is_gram() {
            self.gram.add_rows(Mat::from_fn(fit_idx.len(), l, |i, j| {
                rows[fit_idx[i] * l + j] as f64
            }));
        }
        let batch = Batch {
            cols,
            runs: col_runs,
            data,
            hold: hold_idx,
            norm2: row_norm2,
        };
        self.rows.push(pixels, batch);
        self.seconds.gram += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// The operator of a fit of `energy` on `a` lit lights (`exclude_held_out`: the held-out
    /// rows are not in it).
    fn operator(&mut self, energy: f64, exclude_held_out: bool, a: usize) -> Operator {
        match self.gram.lower() {
            Some(g) if 1.0 - energy >= F32_OPERATOR_MIN_TAIL => {
                let mut o = GramF32::from_lower(g);
                if !exclude_held_out {
                    // Every sampled row in the operator: the held-out rows' Gram is added into
                    // the f32 image once, rather than applied through the rows at every step.
                    let pos = positions(&self.gram.support(), self.lights);
                    o.add_held_out(self.rows.batches(), &pos);
                    self.flops.gram += (self.rows.hold_rows * a * a) as f64;
                }
                Operator::F32(o)
            }
            _ => Operator::F64(self.gram.operator()),
        }
    }

    /// Chooses N for the current sample (`exclude_held_out`: N is chosen on the fitted rows
    /// alone, the held-out ones estimating the loss); `None` when no `N` meets the target. The
    /// fit is kept as the warm start, from which [`Self::basis`] forms the basis.
    fn choose(
        &mut self,
        energy: f64,
        exclude_held_out: bool,
    ) -> Result<Option<usize>, CompressError> {
        let l = self.lights;
        let rows_in_op = if exclude_held_out {
            self.rows.fit_rows
        } else {
            self.rows.fit_rows + self.rows.hold_rows
        };
        let support = self.gram.support();
        let a = support.len().max(1);
        let op = self.operator(energy, exclude_held_out, a);
        let cap = a.min(rows_in_op).max(1);
        // Warm start: room for N to grow with the sample (by the growth the last sizes
        // measured), since a block too small to hold the new N is thrown away and redone larger.
        let mut b = match &self.warm {
            Some(w) => {
                let n = w.n as f64 * self.n_growth();
                ((n * 1.25) as usize + 16).max(32)
            }
            None => (rows_in_op / 4).max(64),
        }
        .min(cap);
        // In-sample: the fraction `energy` of the operator's rows (the fitted ones when some
        // are held out, whose loss then only estimates the budget).
        let total = if exclude_held_out {
            self.rows.norm2_fit
        } else {
            self.rows.norm2_fit + self.rows.norm2_hold
        };
        let held = (!exclude_held_out).then(|| self.rows.batches());
        // Whether the products go through the fitted rows' operator alone (the held-out rows
        // are out of it, or in its f32 image).
        let fit_only = exclude_held_out || matches!(op, Operator::F32(_));
        loop {
            let t0 = Instant::now();
            let mut rng = Pcg64::seed_from_u64(self.rng.random());
            let warm = self.warm.as_ref().map(|w| w.start(b, &support, l));
            // `fit` only fits a sample with a non-zero entry, so some light is lit.
            debug_assert!(!support.is_empty());
            let RitzBlock { q, u, lambda } = ritz(
                |q| match &op {
                    Operator::F32(o) => o.apply(q),
                    Operator::F64(g) => self.gram.apply(g.as_ref(), &support, q, held),
                },
                a,
                b,
                warm.as_ref().map(|w| w.as_ref()),
                POWER_STEPS,
                &mut rng,
            )?;
            self.seconds.eigen += t0.elapsed().as_secs_f64();
            self.flops.eigen += self.ritz_flops(a, b, fit_only);
            let exact = b == cap;
            let accept = if exact { b } else { (b * 4 / 5).max(1) };
            let t0 = Instant::now();
            let n = count_for_energy(&lambda[..accept], total, energy, exact);
            self.seconds.choose += t0.elapsed().as_secs_f64();
            let warm = |n| Warm {
                q,
                u,
                support: support.clone(),
                n,
            };
            match n {
                Some(n) => {
                    self.warm = Some(warm(n));
                    return Ok(Some(n));
                }
                None if !exact => {
                    // Twice as wide: each try costs a whole subspace iteration, and a cold
                    // block sized from the rows (`s / 4`) can be far short of N.
                    b = (2 * b).min(cap);
                    self.warm = Some(warm(accept));
                }
                None => {
                    self.warm = Some(warm(accept));
                    return Ok(None);
                }
            }
        }
    }

    /// Flops of one [`ritz`] call on `a` lit lights with `b` columns: its `POWER_STEPS + 1`
    /// operator products (`2 a² b` each through the Gram, plus `4 h a b` for `h` held-out rows
    /// applied through their rows unless `fit_only`; `4 s a b` through the rows), as many
    /// Cholesky QR passes (`2 a b²` each) and the Rayleigh–Ritz product `Qᵀ Z` (`2 a b²`; the
    /// rotation `Q U` is counted where [`Self::basis`] forms it).
    fn ritz_flops(&self, a: usize, b: usize, fit_only: bool) -> f64 {
        let (l, b) = (a as f64, b as f64);
        let rows = if fit_only {
            self.rows.fit_rows
        } else {
            self.rows.fit_rows + self.rows.hold_rows
        } as f64;
        let product = if self.gram.is_gram() {
            2.0 * l * l * b
                + if fit_only {
                    0.0
                } else {
                    4.0 * self.rows.hold_rows as f64 * l * b
                }
        } else {
            4.0 * rows * l * b
        };
        let steps = (POWER_STEPS + 1) as f64;
        steps * product + steps * 2.0 * l * b * b + 2.0 * l * b * b
    }

    /// The first `k` Ritz vectors of the last fit (`l × k`, orthonormal): `Q U` for those
    /// columns alone, counted with the eigen problem's flops.
    fn basis(&mut self, k: usize) -> Option<Mat<f64>> {
        let w = self.warm.as_ref()?;
        let k = k.min(w.q.ncols());
        self.flops.eigen += 2.0 * (w.q.nrows() * w.q.ncols() * k) as f64;
        let t0 = Instant::now();
        let v = scatter_rows(w.vectors(k).as_ref(), &w.support, self.lights);
        self.seconds.eigen += t0.elapsed().as_secs_f64();
        Some(v)
    }

    /// The factor by which N is expected to have grown from the last fitted sample to the
    /// current one: per doubling, the growth the last two fitted sizes measured (taken per
    /// doubling between them: a fourfold step counts as two), clamped to
    /// `[WARM_GROWTH_MIN, 2]`, or [`WARM_GROWTH`] before there are two; raised to the number
    /// of doublings since the last fitted size (at least one).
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

    /// Fits a sample of `s` rows and records its N (`exclude_held_out` where some rows are
    /// held out).
    fn fit_and_record(
        &mut self,
        energy: f64,
        exclude_held_out: bool,
    ) -> Result<Option<usize>, CompressError> {
        let chosen = self.choose(energy, exclude_held_out)?;
        self.history.push([self.sample.len(), chosen.unwrap_or(0)]);
        Ok(chosen)
    }
}

/// Fits the global basis to the cached sample grown to `sample_rows` active pixels.
/// `held_out`: rows may be held out to estimate the loss (the default energy).
/// `progress(rows, of)` is told the sample rows fetched so far and those of the sample being
/// reached. The basis is finished only where `used` says it will be used: a sample that will
/// be grown for N's stability is used for nothing but its N and its history, so its basis
/// comes back without its vectors (`v` has no columns: its N is the last of `n_by_sample`),
/// its Gram `VᵀV` and its support (empty) and without the loss estimate (`loss2_est` NaN).
pub(crate) fn fit(
    cache: &mut BasisCache,
    source: &dyn TransportSource,
    sample_rows: usize,
    energy: f64,
    held_out: bool,
    progress: &dyn Fn(usize, usize),
    used: &dyn Fn(&GlobalBasis) -> bool,
) -> Result<GlobalBasis, CompressError> {
    let l = source.lights();
    let p = cache.strata.active();
    let target = sample_rows.min(p);
    let exclude = |n: usize| held_out && n >= 64 && n < p;
    // A large first sample is reached by doublings from COLD_SAMPLE rows, each subspace
    // iteration warm-started from the last: a cold start needs b ≈ s/4 columns, the chain only
    // ≈ 1.25 N at each step.
    if cache.warm.is_none() && cache.sample.is_empty() && energy < 1.0 - 1e-8 {
        let mut s = COLD_SAMPLE;
        while s < target {
            cache.grow_to(source, s, progress)?;
            if cache.rows.max_abs > 0.0 {
                cache.fit_and_record(energy, exclude(cache.sample.len()))?;
            }
            s *= 2;
        }
    }
    cache.grow_to(source, target, progress)?;
    let first = || Mat::from_fn(l, 1, |i, _| if i == 0 { 1.0 } else { 0.0 });
    // The basis, or (for the subspace iteration's, formed only if used) how many of the last
    // fit's Ritz vectors it takes.
    let (v, fitted, held_out) = if energy >= 1.0 - 1e-8 {
        (Some(exact_basis(cache, source, energy)?), None, false)
    } else if cache.rows.max_abs == 0.0 {
        (Some(first()), None, false)
    } else {
        let held_out = exclude(cache.sample.len());
        let chosen = cache.fit_and_record(energy, held_out)?;
        // No N met the target: every vector of the last fit.
        (None, Some(chosen.unwrap_or(usize::MAX)), held_out)
    };
    let s = cache.sample.len();
    let norm2_all = cache.rows.norm2_fit + cache.rows.norm2_hold;
    let mut basis = GlobalBasis {
        v: Mat::zeros(l, 0),
        gram: BasisGram::new(Mat::zeros(0, 0)),
        sample: cache.sample.clone(),
        norm2_est: norm2_all * p as f64 / s as f64,
        loss2_est: f64::NAN,
        n_by_sample: cache.history.clone(),
        held_out,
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
        basis.gram = BasisGram::of(basis.v.as_ref());
        (basis.support, basis.v_support) = GlobalBasis::support_of(basis.v.as_ref());
        let t0 = Instant::now();
        basis.loss2_est = loss2_estimate(cache, &basis, held_out, p);
        cache.seconds.choose += t0.elapsed().as_secs_f64();
    }
    Ok(basis)
}

/// The estimate of the global loss over all `p` active rows: on the held-out rows when N was
/// chosen without them (`held_out`), else the in-sample loss over every sampled row
/// (optimistic, exact when every row is sampled).
fn loss2_estimate(cache: &BasisCache, b: &GlobalBasis, held_out: bool, p: usize) -> f64 {
    let rows = &cache.rows;
    if held_out {
        let loss2 = holdout::held_out_loss2(
            rows,
            cache.lights,
            &b.support,
            b.v_support.as_ref(),
            &b.gram,
        );
        loss2 * p as f64 / rows.hold_rows as f64
    } else {
        let s = cache.sample.len();
        holdout::in_sample_loss2(&cache.gram, rows, b.v.as_ref(), b.gram.g.as_ref()) * p as f64
            / s as f64
    }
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

#[cfg(test)]
mod tests;
