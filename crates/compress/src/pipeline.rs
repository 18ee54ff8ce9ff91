//! `compress`: global basis, per-tile projection, the chosen method's blocks, and the exact
//! final truncation (DESIGN §5).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use faer::Mat;
use serde::Serialize;

use crate::basis::{BasisCache, BasisSeconds, CachedRows, GlobalBasis, global_basis};
use crate::checkpoint::{Attempt, Checkpoint, TileResult, Tiles};
use crate::leaf::{KEEP, Leaf, assemble, choose_tau};
use crate::linalg::FactorPath;
use crate::params::{MuEstimate, estimate_mu};
use crate::rows::{
    Basis32, F32_PROJECTION_MIN_TOLERANCE, Rect, TileData, Timers, project_tile, tiles,
};
use crate::tree::{BlockCtx, TreeStats, fixed_blocks, quadtree, single_leaf};
use crate::{
    CompressError, CompressSettings, ErrorStats, Method, Model, Progress, TransportSource, cpca,
};

/// Wall and thread-summed times of a compression, in seconds.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Seconds {
    /// Sampling rows and fitting `V_g` (wall, the last attempt).
    pub global_basis: f64,
    /// Where the global basis time went, summed over every attempt (sample growth, retries).
    pub global_basis_split: BasisSeconds,
    /// The §5.1 μ estimate (wall).
    pub mu_estimate: f64,
    /// The pass over all tiles (wall), including rows, projection and per-tile blocks.
    pub tiles: f64,
    /// Inside the source's `rows` (summed over threads: the bake when the source traces).
    pub rows: f64,
    /// `X = T V_g` (summed over threads).
    pub projection: f64,
    /// Block factorisations of the quadtree / fixed blocks (summed over threads).
    pub blocks: f64,
    /// CPCA clustering and cluster factorisation (wall).
    pub clustering: f64,
    /// Final truncation and assembly (wall).
    pub finalize: f64,
    /// Everything (wall).
    pub total: f64,
}

/// Counted floating-point operations (a multiply-add is two).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Flops {
    /// The global basis, summed over every attempt.
    pub global_basis: crate::BasisFlops,
    /// `X = T V_g` and the exact global loss of every pass over the rows (summed over
    /// threads, as [`Seconds::projection`]): f32 products on the streamed methods' f32 route
    /// (tolerances from 0.01), whose exact leaf errors count with the blocks' time instead.
    pub projection: f64,
}

/// What a compression did and achieved; serialised into `relight bake --json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CompressReport {
    /// Method (`adaptive`, `global`, `blocks:B`, `cpca:K`, `cpca-adaptive`).
    pub method: String,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Lights `l`.
    pub lights: usize,
    /// Active pixels `P`.
    pub active_pixels: usize,
    /// Tolerance ε.
    pub tolerance: f64,
    /// Energy fraction the global basis was fitted to.
    pub energy: f64,
    /// Global basis count `N`.
    #[serde(rename = "N")]
    pub n_global: usize,
    /// Rows in the global-basis sample.
    pub sample_rows: usize,
    /// Whether the global loss was estimated on sample rows held out of the fit (the
    /// default energy), rather than in-sample.
    pub loss_estimated_on_held_out_rows: bool,
    /// `[rows, N]` for nested stratified sub-samples (¼, ½, all): N should be stable.
    pub n_by_sample: Vec<[usize; 2]>,
    /// Timings.
    pub seconds: Seconds,
    /// Floating-point operations of the global basis (every attempt) and of `X = T V_g` with
    /// its loss `Σ x G xᵀ` (`2 p l N + 2 p N²` per pass over `p` rows): with [`Seconds`], the
    /// achieved rates.
    pub flops: Flops,
    /// The §5.1 parameter estimate (μ, p*, predicted clusters).
    pub estimate: MuEstimate,
    /// Mean μ over the splits the quadtree / binary CPCA evaluated.
    pub mu_measured: Option<f64>,
    /// Splits evaluated.
    pub splits_tried: usize,
    /// Splits taken (`d > 0`).
    pub splits_taken: usize,
    /// Blocks (clusters) in the model.
    pub blocks: usize,
    /// Mean `n_i` over blocks.
    pub mean_n: f64,
    /// Largest `n_i`.
    pub max_n: usize,
    /// `Σ n_i N`: the global-to-local term of the cost.
    pub cost_global_term: u64,
    /// `Σ n_i p_i`: the local-to-pixel term of the cost.
    pub cost_pixel_term: u64,
    /// `Σ n_i (N + p_i)`.
    pub cost_total: u64,
    /// `cost_total / P`.
    pub cost_per_pixel: f64,
    /// `N`: what global PCA costs per pixel, for comparison.
    pub global_pca_cost_per_pixel: f64,
    /// `‖T‖_F`.
    pub norm_t: f64,
    /// `‖T (I − V_g V_gᵀ)‖_F`.
    pub global_loss: f64,
    /// Block truncation loss `(Σ_i Σ_{k ≥ n_i} σ_ik²)^½`.
    pub block_loss: f64,
    /// Achieved `‖T − T̃‖_F / ‖T‖_F` (exact, up to the f32 rounding of the stored factors).
    pub rel_error: f64,
    /// The sample's estimate of `‖T‖_F`.
    pub norm_t_estimate: f64,
    /// The sample's estimate of the global loss.
    pub global_loss_estimate: f64,
    /// The image error under the probe lights (`image-adaptive` only).
    pub image_error: Option<crate::accuracy::ImageAccuracy>,
    /// Whether the streamed pass had to be repeated with the exact budget.
    pub second_pass: bool,
    /// Times the compression was repeated with a 2× larger sample because the global basis
    /// left too little of the budget, or grown (see [`FIRST_GROWTH`]) because the last growth
    /// moved N by more than [`N_STABLE`] (default energy only).
    pub sample_retries: usize,
}

/// Compresses the transport matrix of `source` (DESIGN §5).
///
/// The error guarantee `‖T − T̃‖_F ≤ ε ‖T‖_F` is exact in f64 for the stored basis; the f32
/// rounding of `U_i` and `W_i` adds about 1e-7 relative. Errors: invalid settings, a source
/// failure, a non-finite entry, no active pixel, or (when `energy` is given, or the sample
/// misses most of T) a global loss that leaves no budget for the blocks.
///
/// With the default energy, a sample that misses so much of `T` that the global loss alone
/// (measured on held-out sample rows, or after the pass) leaves the blocks less than a tenth of
/// the budget is not an error: the compression is repeated with a sample twice as large (at
/// most all active rows, whose exact fit always leaves half the budget), and `sample_retries`
/// in the report says how often. The sample also grows while N is not stable
/// ([`FIRST_GROWTH`]-fold the first time from a small first sample, then doubling): until two
/// consecutive sample sizes
/// give Ns within [`N_STABLE`] (10 %) of each other, or the sample is every active row
/// (`n_by_sample` lists them).
pub fn compress(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(Model, CompressReport), CompressError> {
    compress_with_checkpoint(source, settings, progress, None)
}

/// [`compress`], saving each finished stage and tile in `checkpoint` and reusing what an
/// earlier, interrupted run saved there (see [`Checkpoint`]).
///
/// The model is the same, bit for bit, as [`compress`] gives for the same source and
/// settings, however much of it was resumed; only the timings in the report differ. Errors as
/// [`compress`], and [`CompressError::Settings`] when `checkpoint` was opened for other
/// settings or another source. Failures to save are not errors: see
/// [`Checkpoint::stats`].
pub fn compress_with_checkpoint(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    progress: &(dyn Fn(Progress) + Sync),
    checkpoint: Option<&Checkpoint>,
) -> Result<(Model, CompressReport), CompressError> {
    crate::linalg::fix_parallelism();
    if checkpoint.is_some_and(|c| !c.matches(source, settings)) {
        return Err(CompressError::Settings(
            "the checkpoint was opened for other settings or another source".into(),
        ));
    }
    if settings.method == Method::ImageAdaptive {
        return Err(CompressError::Settings(
            "image-adaptive compression needs probe lights: call compress_image".into(),
        ));
    }
    let t_start = Instant::now();
    let mut s = settings.clone();
    let mut retries = 0;
    let mut n_growths = 0;
    // The global-basis sample survives retries: a retry only fetches and adds the new rows.
    let mut cache = None;
    loop {
        match compress_once(source, &s, progress, checkpoint, &mut cache) {
            // N moved by more than N_STABLE with the last growth: a larger sample.
            Ok(None) => {
                let cold = s.sample_rows <= crate::basis::COLD_SAMPLE;
                let growth = if n_growths == 0 && cold {
                    FIRST_GROWTH
                } else {
                    2
                };
                s.sample_rows = s.sample_rows.saturating_mul(growth);
                n_growths += 1;
                retries += 1;
            }
            Err(CompressError::NoBlockBudget { .. })
                if settings.energy.is_none()
                    && s.sample_rows < source.width() * source.height() =>
            {
                s.sample_rows = s.sample_rows.saturating_mul(2);
                retries += 1;
            }
            Ok(Some((m, mut r))) => {
                r.sample_retries = retries;
                r.seconds.total = t_start.elapsed().as_secs_f64();
                return Ok((m, r));
            }
            Err(e) => return Err(e),
        }
    }
}

fn compress_once(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    progress: &(dyn Fn(Progress) + Sync),
    checkpoint: Option<&Checkpoint>,
    cache: &mut Option<BasisCache>,
) -> Result<Option<(Model, CompressReport)>, CompressError> {
    let saved = checkpoint.map(|c| c.attempt(settings.sample_rows));
    let t_start = Instant::now();
    settings.validate()?;
    let (width, height, l) = (source.width(), source.height(), source.lights());
    let cube = ((l / 6) as f64).sqrt().round() as usize;
    if l == 0 || 6 * cube * cube != l {
        return Err(CompressError::Settings(format!(
            "{l} lights is not a cubemap size 6·R²"
        )));
    }
    let mask: Vec<u8> = (0..width * height)
        .map(|p| u8::from(source.active(p)))
        .collect();
    let active: Vec<u32> = (0..width * height)
        .filter(|&p| mask[p] != 0)
        .map(|p| p as u32)
        .collect();
    if active.is_empty() {
        return Err(CompressError::NoActivePixels);
    }
    let big_p = active.len();
    let eps2 = settings.tolerance * settings.tolerance;
    let energy = settings.energy_fraction();

    // 1. Global basis.
    progress(Progress {
        stage: "global basis",
        done: cache.as_ref().map_or(0, BasisCache::sample_len),
        total: settings.sample_rows.min(big_p),
    });
    let t0 = Instant::now();
    // A basis whose sample is grown for N's stability (checked below) is not used: only its N
    // and history are read (`global_basis` leaves the rest unfinished).
    let grows = |b: &GlobalBasis| {
        b.held_out
            && b.sample.len() < STABLE_SAMPLE_MAX
            && !n_is_stable(&b.n_by_sample, settings.n_stable)
    };
    let used = |b: &GlobalBasis| !grows(b);
    // An attempt saved as stopped (its sample grew) needs nothing more than its verdict.
    if let Some(stop) = saved.as_ref().and_then(Attempt::load_stop) {
        return stop.into_result(settings.tolerance);
    }
    let (basis, fitted) = match saved.as_ref().and_then(|a| a.load_basis(l)) {
        Some(b) => (b, false),
        None => {
            let cache = cache.get_or_insert_with(|| {
                let mut c = BasisCache::new(&active, l, settings.seed);
                c.use_bf16(settings.energy_fraction());
                c
            });
            // The bar counts sample rows fetched out of the sample being reached (it grows
            // with each doubling of the stability rule).
            let rows_done = |done: usize, total: usize| {
                progress(Progress {
                    stage: "global basis",
                    done,
                    total,
                })
            };
            // Earlier attempts whose basis was loaded did not grow the cache: replay them, so
            // this fit starts where it would in an uninterrupted run.
            for rows in checkpoint.map(Checkpoint::take_replays).unwrap_or_default() {
                global_basis(
                    cache,
                    source,
                    rows,
                    energy,
                    settings.energy.is_none(),
                    &rows_done,
                    &|_| false,
                )?;
            }
            let b = global_basis(
                cache,
                source,
                settings.sample_rows,
                energy,
                settings.energy.is_none(),
                &rows_done,
                &used,
            )?;
            (b, true)
        }
    };
    let stop = stop_of(&basis, settings, eps2, grows(&basis));
    if fitted && let Some(a) = &saved {
        // A stopped attempt keeps only its verdict: its basis (36 MB at the default scene's
        // N) is never read again, as a resume skips straight to the next sample.
        match stop {
            Some(s) => a.save_stop(s),
            None => a.save_basis(&basis),
        }
    }
    if let Some(s) = stop {
        return s.into_result(settings.tolerance);
    }
    let n_global = basis.n();
    let mut report = CompressReport {
        method: settings.method.to_string(),
        width,
        height,
        lights: l,
        active_pixels: big_p,
        tolerance: settings.tolerance,
        energy,
        n_global,
        sample_rows: basis.sample.len(),
        n_by_sample: basis.n_by_sample.clone(),
        loss_estimated_on_held_out_rows: basis.held_out,
        norm_t_estimate: basis.norm2_est.sqrt(),
        global_loss_estimate: basis.loss2_est.sqrt(),
        global_pca_cost_per_pixel: n_global as f64,
        ..Default::default()
    };
    report.seconds.global_basis = t0.elapsed().as_secs_f64();
    if let Some(c) = cache.as_ref() {
        report.seconds.global_basis_split = c.seconds.clone();
        report.flops.global_basis = c.flops.clone();
    }
    progress(Progress {
        stage: "global basis",
        done: basis.sample.len(),
        total: basis.sample.len(),
    });
    let budget_est = eps2 * basis.norm2_est - basis.loss2_est;
    let tau_est = budget_est.max(0.0) / big_p as f64;
    let timers = Timers::default();
    // From here on, the rows the sample fetched come from the cache, the others from `source`.
    let source = &CachedRows {
        inner: source,
        cache: cache.as_ref(),
        stash: Default::default(),
    };

    // 2. μ estimate (§5.1).
    let t0 = Instant::now();
    if let Some(step) = basis.sample.len().checked_div(settings.mu_centres) {
        progress(Progress {
            stage: "mu estimate",
            done: 0,
            total: 1,
        });
        let step = step.max(1);
        let centres: Vec<u32> = basis
            .sample
            .iter()
            .skip(step / 2)
            .step_by(step)
            .take(settings.mu_centres)
            .copied()
            .collect();
        let max_side = settings.tile.clamp(2, 32);
        report.estimate = match saved.as_ref().and_then(|a| a.load_mu()) {
            Some(m) => m,
            None => {
                // The patches' unsampled rows are kept for the pass over the tiles.
                source.stash.keep(true);
                let fast = settings.tolerance >= F32_PROJECTION_MIN_TOLERANCE;
                let m = estimate_mu(
                    source, &basis, &centres, max_side, tau_est, big_p, &timers, fast,
                );
                source.stash.keep(false);
                let m = m?;
                if let Some(a) = &saved {
                    a.save_mu(&m);
                }
                m
            }
        };
        progress(Progress {
            stage: "mu estimate",
            done: 1,
            total: 1,
        });
    }
    report.seconds.mu_estimate = t0.elapsed().as_secs_f64();

    let ctx = BlockCtx {
        n_global,
        gram: &basis.gram,
        v: Some(basis.v_support.as_ref()),
        tau: tau_est,
        tau_keep: tau_est * KEEP,
        min_block: settings.min_block,
        path: FactorPath::Auto,
    };
    let (leaves, sums, stats) = match settings.method {
        Method::Adaptive | Method::Blocks(_) => {
            let pass = |ctx: &BlockCtx<'_>| {
                let store = saved.as_ref().map(|a| a.leaves(ctx.tau, ctx.tau_keep));
                streamed(source, settings, &basis, ctx, &timers, progress, store)
            };
            let t0 = Instant::now();
            let (leaves, sums, stats) = pass(&ctx)?;
            report.seconds.tiles = t0.elapsed().as_secs_f64();
            let budget = exact_budget(&sums, eps2, settings.tolerance)?;
            if choose_tau(&leaves, budget).is_some() {
                (leaves, sums, stats)
            } else {
                // The sample overestimated the budget: repeat with the exact one, which
                // `choose_tau` then meets by construction.
                report.second_pass = true;
                let tau = budget / big_p as f64;
                let exact = BlockCtx {
                    tau,
                    tau_keep: tau,
                    ..ctx
                };
                let t0 = Instant::now();
                let out = pass(&exact)?;
                report.seconds.tiles += t0.elapsed().as_secs_f64();
                out
            }
        }
        Method::Global | Method::Cpca(_) | Method::CpcaAdaptive | Method::ImageAdaptive => {
            let t0 = Instant::now();
            let store = saved.as_ref().map(|a| a.projected());
            let all = project_all(source, settings.tile, &basis, &timers, progress, store)?;
            report.seconds.tiles = t0.elapsed().as_secs_f64();
            let budget = exact_budget(&all.sums, eps2, settings.tolerance)?;
            let tau = budget / big_p as f64;
            let exact = BlockCtx {
                tau,
                tau_keep: tau,
                ..ctx
            };
            let t0 = Instant::now();
            progress(Progress {
                stage: "clustering",
                done: 0,
                total: 1,
            });
            let full = Rect {
                x0: 0,
                y0: 0,
                w: width as u32,
                h: height as u32,
            };
            let (leaves, stats) = match settings.method {
                Method::Global => (
                    vec![single_leaf(
                        full,
                        all.pixels.clone(),
                        all.x.as_ref(),
                        &exact,
                    )?],
                    TreeStats::default(),
                ),
                Method::Cpca(k) => (
                    cpca::cpca(
                        all.x.as_ref(),
                        &all.pixels,
                        width as u32,
                        k,
                        settings.cpca_iterations,
                        &exact,
                        settings.seed,
                    )?,
                    TreeStats::default(),
                ),
                _ => cpca::cpca_adaptive(
                    all.x.as_ref(),
                    &all.pixels,
                    width as u32,
                    settings.cpca_initial,
                    settings.cpca_iterations,
                    &exact,
                    settings.seed,
                )?,
            };
            progress(Progress {
                stage: "clustering",
                done: 1,
                total: 1,
            });
            report.seconds.clustering = t0.elapsed().as_secs_f64();
            (leaves, all.sums, stats)
        }
    };

    // 3. Exact truncation to the budget.
    let t0 = Instant::now();
    progress(Progress {
        stage: "finalize",
        done: 0,
        total: 1,
    });
    let budget = exact_budget(&sums, eps2, settings.tolerance)?;
    let tau = choose_tau(&leaves, budget).ok_or(CompressError::Factorization {
        what: "budget allocation (internal: the exact pass cannot meet its budget)",
    })?;
    let a = assemble(&leaves, tau, n_global);
    report.seconds.finalize = t0.elapsed().as_secs_f64();
    progress(Progress {
        stage: "finalize",
        done: 1,
        total: 1,
    });

    let norm_t = sums.norm2.sqrt();
    let rel_error = if sums.norm2 > 0.0 {
        ((sums.loss2 + a.loss2).max(0.0) / sums.norm2).sqrt()
    } else {
        0.0
    };
    let error = ErrorStats {
        norm_t,
        global_loss: sums.loss2.sqrt(),
        block_loss: a.loss2.max(0.0).sqrt(),
        rel_error,
    };
    let model = Model {
        width: width as u32,
        height: height as u32,
        cube: cube as u32,
        n_global: n_global as u32,
        tolerance: settings.tolerance,
        method: settings.method.to_string(),
        error,
        meta_json: String::new(),
        basis: basis.to_f32(),
        lit: Vec::new(),
        accuracy: None,
        blocks: a.blocks,
        pixels: a.pixels,
        u: a.u,
        w: a.w,
        sigma: a.sigma,
        albedo: Vec::new(),
        mask,
        normal: Vec::new(),
    };

    report.seconds.rows = Timers::secs(&timers.rows);
    report.seconds.projection = Timers::secs(&timers.projection);
    report.flops.projection = timers
        .projection_flops
        .load(std::sync::atomic::Ordering::Relaxed) as f64;
    report.seconds.blocks = Timers::secs(&timers.blocks);
    report.mu_measured = (stats.mu_count > 0).then(|| stats.mu_sum / stats.mu_count as f64);
    report.splits_tried = stats.splits_tried;
    report.splits_taken = stats.splits_taken;
    report.blocks = model.blocks.len();
    report.mean_n =
        model.blocks.iter().map(|b| b.n as f64).sum::<f64>() / model.blocks.len().max(1) as f64;
    report.max_n = model.blocks.iter().map(|b| b.n as usize).max().unwrap_or(0);
    report.cost_global_term = model
        .blocks
        .iter()
        .map(|b| b.n as u64 * n_global as u64)
        .sum();
    report.cost_pixel_term = model.blocks.iter().map(|b| b.n as u64 * b.p as u64).sum();
    report.cost_total = model.cost_total();
    report.cost_per_pixel = model.cost_per_pixel();
    report.norm_t = norm_t;
    report.global_loss = error.global_loss;
    report.block_loss = error.block_loss;
    report.rel_error = rel_error;
    report.seconds.total = t_start.elapsed().as_secs_f64();
    Ok(Some((model, report)))
}

/// Default largest relative change of N over the last growth of the sample for N to count
/// as stable (default energy, [`CompressSettings::n_stable`]): while N moves more, the sample
/// grows ([`FIRST_GROWTH`]-fold the first time from a small first sample, then doubling, up
/// to every active row).
pub const N_STABLE: f64 = 0.1;

/// The first growth of the sample for N's stability is fourfold where the sample it grows
/// from has at most 4096 rows (the default first sample: the largest a subspace iteration
/// starts cold on); later ones, and every growth from a larger sample (a larger first sample,
/// or one a retry for the budget has already doubled), double. Every fitted sample size
/// costs a subspace iteration whose price is set by its block width (≈ 1.25 N) and the lit
/// lights, not by the rows, and the rows a skipped size would have fetched are all in the
/// larger sample anyway: so going from a small first sample straight to 4× saves one
/// iteration of the chain (the warm start's block is widened by the growth of both
/// doublings, see the basis module), and comparing N over a fourfold growth is the stricter
/// test of stability. (From a larger first sample that stricter test would fail where two
/// doublings pass: from 8192 rows, 609 → 733 over 4× where 609 → 696 → 733 stops at 32768.) On the default scene (256², R = 32) the chain 4096 → 16384 → 32768
/// counts 3.35·10¹¹ flops of subspace iteration against 4.03·10¹¹ for 4096 → 8192 → 16384 →
/// 32768, and its timer read lower in each of five alternating rounds (medians 4.59 against
/// 4.99 s), for the same final sample and a model 0.3 % cheaper per pixel (51.34 against 51.49
/// multiply-adds: its last block is wider, 1092 columns against 1010).
pub const FIRST_GROWTH: usize = 4;

/// The sample stops doubling for N's stability at this many rows (the held-out rows it keeps
/// cost `⅕ s l` f64: 2 GB at l = 6144); doublings for the budget may go on to every row.
pub const STABLE_SAMPLE_MAX: usize = 65536;

/// Whether the last two sample sizes in `history` (`[rows, N]`, see
/// [`CompressReport::n_by_sample`]) gave Ns within `tol` (relative) of each other; always with
/// an infinite `tol`.
fn n_is_stable(history: &[[usize; 2]], tol: f64) -> bool {
    if tol.is_infinite() {
        return true;
    }
    match history {
        [.., [_, a], [_, b]] if *a > 0 && *b > 0 => {
            (*b as f64 - *a as f64).abs() <= tol * *a as f64
        }
        _ => false,
    }
}

/// Why an attempt ends before its pass over the tiles; a checkpoint keeps only this of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Stop {
    /// N moved by more than [`N_STABLE`] with the last growth: a larger sample.
    Grow,
    /// The (estimated) global loss `loss2` of `‖T‖² ≈ norm2` leaves the blocks too little of
    /// the budget: a larger sample with the default energy, else the error.
    NoBudget {
        /// Estimated squared global loss.
        loss2: f64,
        /// Estimated `‖T‖²`.
        norm2: f64,
    },
}

impl Stop {
    fn into_result<T>(self, tolerance: f64) -> Result<Option<T>, CompressError> {
        match self {
            Stop::Grow => Ok(None),
            Stop::NoBudget { loss2, norm2 } => Err(no_budget(loss2, norm2, tolerance)),
        }
    }
}

/// Whether the attempt with `basis` stops before the pass (`grows`: the sample grows for N's
/// stability).
fn stop_of(
    basis: &GlobalBasis,
    settings: &CompressSettings,
    eps2: f64,
    grows: bool,
) -> Option<Stop> {
    // Default energy: N must be stable as the sample grows (issue: "N stable as the sample
    // grows"): while the last growth moved it by more than N_STABLE, fit a larger sample,
    // also before the expensive pass. The held-out flag says the sample is not every row.
    // (Checked before the budget, which would only ask for the same larger sample: a too
    // small budget retries with a doubled sample too, whenever rows are held out.)
    if grows {
        return Some(Stop::Grow);
    }
    let (loss2, norm2) = (basis.loss2_est, basis.norm2_est);
    let budget_est = eps2 * norm2 - loss2;
    // A given energy whose global loss alone exceeds the tolerance; with the default energy,
    // held-out rows that say the basis leaves under a tenth of the budget to the blocks: fit
    // a larger sample before the expensive pass (see `compress`).
    let short = if settings.energy.is_some() {
        budget_est < -1e-12 * norm2
    } else {
        basis.held_out && budget_est < 0.1 * eps2 * norm2
    };
    short.then_some(Stop::NoBudget { loss2, norm2 })
}

/// Exact sums over all active rows.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Sums {
    pub norm2: f64,
    pub loss2: f64,
}

fn no_budget(loss2: f64, norm2: f64, tolerance: f64) -> CompressError {
    CompressError::NoBlockBudget {
        global_rel: (loss2 / norm2.max(f64::MIN_POSITIVE)).sqrt(),
        tolerance,
    }
}

/// `ε² ‖T‖² − ‖T (I − V Vᵀ)‖²` (squared), refusing when the global loss alone exceeds the tolerance (up to
/// 1e-12 of ‖T‖², f64 rounding of the sums).
fn exact_budget(s: &Sums, eps2: f64, tolerance: f64) -> Result<f64, CompressError> {
    let b = eps2 * s.norm2 - s.loss2;
    if b < -1e-12 * s.norm2 {
        return Err(no_budget(s.loss2, s.norm2, tolerance));
    }
    // 1e-12 ‖T‖² of slack for the rounding of the f64 sums (so that ε = 1 gives the empty model).
    Ok(b.max(0.0) + 1e-12 * s.norm2)
}

type Streamed = (Vec<Leaf>, Sums, TreeStats);

/// Active pixels in each of `rects`: the work of a tile, for [`longest_first`].
fn active_counts(source: &dyn TransportSource, rects: &[Rect]) -> Vec<usize> {
    rects
        .iter()
        .map(|&r| crate::rows::active_in(source, r).len())
        .collect()
}

/// `f(i)` for every `i < weights.len()` on the rayon pool, results in index order. Each thread
/// takes the heaviest item not yet started (longest processing time first), so the pass does
/// not end with one thread on a large tile while the other waits: rayon's halving of the index
/// range left the default scene (256², R = 32: 16 tiles of 0 to 4096 active pixels, up to 2.6 s
/// each) with one thread idle for the last 0.8 s. The results, and so the model, do not depend
/// on the order. After an error no further item starts, and the error returned is that of the
/// lowest index that failed.
fn longest_first<R: Send, E: Send>(
    weights: &[usize],
    f: impl Fn(usize) -> Result<R, E> + Sync,
) -> Result<Vec<R>, E> {
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(weights[i]));
    let next = AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let slots: Vec<std::sync::Mutex<Option<Result<R, E>>>> = weights
        .iter()
        .map(|_| std::sync::Mutex::new(None))
        .collect();
    rayon::scope(|s| {
        for _ in 0..rayon::current_num_threads().min(order.len()) {
            s.spawn(|_| {
                while !failed.load(Ordering::Relaxed) {
                    let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) else {
                        break;
                    };
                    let r = f(i);
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                }
            });
        }
    });
    // A slot is empty only when some item failed, and that item's error is returned.
    let mut out = Vec::with_capacity(slots.len());
    for r in slots
        .into_iter()
        .filter_map(|s| s.into_inner().unwrap_or_else(|e| e.into_inner()))
    {
        out.push(r?);
    }
    Ok(out)
}

/// The bounded-memory pass of the adaptive and fixed-block methods: tiles in parallel, each
/// projected and factored, only its leaves kept.
fn streamed(
    source: &CachedRows<'_>,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    ctx: &BlockCtx<'_>,
    timers: &Timers,
    progress: &(dyn Fn(Progress) + Sync),
    store: Option<Tiles<'_>>,
) -> Result<Streamed, CompressError> {
    let tile = match settings.method {
        Method::Blocks(b) => b * settings.tile.div_ceil(b),
        _ => settings.tile,
    };
    let rects = tiles(source.width(), source.height(), tile);
    let done = AtomicUsize::new(0);
    let total = rects.len();
    let width = source.width() as u32;
    let fast = (settings.tolerance >= F32_PROJECTION_MIN_TOLERANCE).then(|| Basis32::new(basis));
    progress(Progress {
        stage: "tiles",
        done: 0,
        total,
    });
    let weights = active_counts(source, &rects);
    let per_tile: Vec<TileResult> =
        longest_first(&weights, |i| -> Result<TileResult, CompressError> {
            let rect = rects[i];
            let saved = store
                .as_ref()
                .and_then(|s| s.load_leaves(i, rect, width, ctx.n_global));
            let result = match saved {
                Some(r) => r,
                None => {
                    let td = project_tile(source, rect, basis, timers, fast.as_ref())?;
                    let t0 = Instant::now();
                    let (leaves, stats) = match settings.method {
                        Method::Blocks(b) => {
                            (fixed_blocks(&td, width, b, ctx)?, TreeStats::default())
                        }
                        _ => quadtree(&td, width, ctx)?,
                    };
                    Timers::add(&timers.blocks, t0);
                    let sums = Sums {
                        norm2: td.norm2,
                        loss2: td.loss2,
                    };
                    if let Some(f) = &fast {
                        f.recycle(td);
                    }
                    let r = (leaves, sums, stats);
                    if let Some(s) = &store {
                        s.save_leaves(i, rect, &r);
                    }
                    r
                }
            };
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(Progress {
                stage: "tiles",
                done: d,
                total,
            });
            Ok(result)
        })?;
    let mut leaves = Vec::new();
    let mut sums = Sums::default();
    let mut stats = TreeStats::default();
    for (l, s, st) in per_tile {
        leaves.extend(l);
        sums.norm2 += s.norm2;
        sums.loss2 += s.loss2;
        stats.merge(&st);
    }
    Ok((leaves, sums, stats))
}

/// Every active row projected: `X` (P × N) with its pixels, for the clustering methods.
pub(crate) struct Projected {
    pub pixels: Vec<u32>,
    pub x: Mat<f64>,
    pub sums: Sums,
}

pub(crate) fn project_all(
    source: &CachedRows<'_>,
    tile: usize,
    basis: &GlobalBasis,
    timers: &Timers,
    progress: &(dyn Fn(Progress) + Sync),
    store: Option<Tiles<'_>>,
) -> Result<Projected, CompressError> {
    let rects = tiles(source.width(), source.height(), tile);
    let done = AtomicUsize::new(0);
    let total = rects.len();
    progress(Progress {
        stage: "tiles",
        done: 0,
        total,
    });
    let width = source.width() as u32;
    let weights = active_counts(source, &rects);
    let parts: Vec<TileData> = longest_first(&weights, |i| -> Result<TileData, CompressError> {
        let rect = rects[i];
        let saved = store
            .as_ref()
            .and_then(|s| s.load_projected(i, rect, width, basis.n()));
        let td = match saved {
            Some(t) => t,
            None => {
                let t = project_tile(source, rect, basis, timers, None)?;
                if let Some(s) = &store {
                    s.save_projected(i, &t);
                }
                t
            }
        };
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(Progress {
            stage: "tiles",
            done: d,
            total,
        });
        Ok(td)
    })?;
    let p: usize = parts.iter().map(|t| t.pixels.len()).sum();
    let mut x = Mat::<f64>::zeros(p, basis.n());
    let mut pixels = Vec::with_capacity(p);
    let mut sums = Sums::default();
    for t in parts {
        x.as_mut()
            .subrows_mut(pixels.len(), t.pixels.len())
            .copy_from(t.x.view());
        pixels.extend_from_slice(&t.pixels);
        sums.norm2 += t.norm2;
        sums.loss2 += t.loss2;
    }
    Ok(Projected { pixels, x, sums })
}

#[cfg(test)]
mod tests {
    use super::longest_first;
    use std::sync::Mutex;

    /// Every item runs once, heaviest first (in order on one thread), and the results come back
    /// in index order; after a failure the error of the lowest failing index is returned.
    #[test]
    fn longest_first_keeps_index_order_and_reports_errors() {
        let weights = [3, 0, 9, 9, 1, 4, 0, 7];
        let run = |threads: usize| {
            let started = Mutex::new(Vec::new());
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let out = pool.install(|| {
                longest_first(&weights, |i| -> Result<usize, String> {
                    started.lock().unwrap().push(i);
                    Ok(10 * i)
                })
            });
            assert_eq!(out.unwrap(), (0..8).map(|i| 10 * i).collect::<Vec<_>>());
            started.into_inner().unwrap()
        };
        assert_eq!(run(1), [2, 3, 7, 5, 0, 4, 1, 6]);
        let mut started = run(3);
        started.sort();
        assert_eq!(started, (0..8).collect::<Vec<_>>());

        let err = longest_first(&weights, |i| -> Result<usize, String> {
            if i == 5 || i == 0 {
                Err(format!("tile {i}"))
            } else {
                Ok(i)
            }
        });
        let err = err.unwrap_err();
        assert!(err == "tile 0" || err == "tile 5", "{err}");
        assert_eq!(
            longest_first(&[], |i| -> Result<usize, ()> { Ok(i) }),
            Ok(vec![])
        );
    }
}
