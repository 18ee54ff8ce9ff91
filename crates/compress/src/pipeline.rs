//! `compress`: the stages of one compression (docs/design.md §5), each its own function: the
//! global basis, the μ estimate, the pass over the tiles and the exact final truncation; and the
//! retries with a larger sample around them.

use std::time::Instant;

use crate::basis::{self, BasisCache, GlobalBasis};
use crate::budget::{self, Budget, KEEP, Sums};
use crate::checkpoint::{Attempt, Checkpoint};
use crate::leaf::{BlockCtx, Leaf, assemble, tails_of};
use crate::metric::SplitStats;
use crate::mu::estimate_mu;
use crate::pass::Pass;
use crate::report::{CompressReport, MuEstimate, StageTimers};
use crate::row_cache::CachedRows;
use crate::stability::{STABLE_SAMPLE_MAX, SampleVerdict, Stop, grown, n_is_stable, stop_of};
use crate::{
    CompressError, CompressSettings, ErrorStats, Method, Model, Progress, TransportSource,
};

/// Compresses the transport matrix of `source` (docs/design.md §5).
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
/// ([`crate::FIRST_GROWTH`]-fold the first time from a small first sample, then doubling):
/// until two consecutive sample sizes give Ns within [`crate::N_STABLE`] of each other, or the
/// sample is every active row (`n_by_sample` lists them).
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
    crate::dense::fix_parallelism();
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
                s.sample_rows = grown(s.sample_rows, n_growths == 0);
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

/// The image a compression covers: its shape, cubemap and active pixels.
struct Image {
    width: usize,
    height: usize,
    lights: usize,
    cube: usize,
    /// Per pixel: 1 where it sees the scene.
    mask: Vec<u8>,
    /// The active pixels, ascending.
    active: Vec<u32>,
}

impl Image {
    /// The image of `source`, refusing a light count that is no cubemap and an image without
    /// an active pixel.
    fn of(source: &dyn TransportSource) -> Result<Image, CompressError> {
        let (width, height, lights) = (source.width(), source.height(), source.lights());
        let cube = ((lights / 6) as f64).sqrt().round() as usize;
        if lights == 0 || 6 * cube * cube != lights {
            return Err(CompressError::Settings(format!(
                "{lights} lights is not a cubemap size 6·R²"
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
        Ok(Image {
            width,
            height,
            lights,
            cube,
            mask,
            active,
        })
    }
}

/// One attempt at a given sample size: `None` when the sample must grow for N's stability.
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
    let image = Image::of(source)?;
    let eps2 = settings.tolerance * settings.tolerance;

    let t0 = Instant::now();
    let basis = match global_basis(
        source,
        settings,
        &image,
        progress,
        checkpoint,
        saved.as_ref(),
        cache,
    )? {
        Ok(b) => b,
        Err(stop) => return stop.into_result(settings.tolerance),
    };
    let mut report = report_of_basis(&image, settings, &basis, cache.as_ref());
    report.seconds.global_basis = t0.elapsed().as_secs_f64();
    let estimate = budget::estimated(eps2, basis.norm2_est, basis.loss2_est, image.active.len());
    let timers = StageTimers::default();
    // From here on, the rows the sample fetched come from the cache, the others from `source`.
    let rows = &CachedRows {
        inner: source,
        cache: cache.as_ref(),
        stash: Default::default(),
    };

    let t0 = Instant::now();
    if let Some(m) = mu_stage(
        rows,
        settings,
        &basis,
        estimate,
        &image,
        &timers,
        progress,
        saved.as_ref(),
    )? {
        report.estimate = m;
    }
    report.seconds.mu_estimate = t0.elapsed().as_secs_f64();

    let ctx = BlockCtx {
        n_global: basis.n(),
        gram: &basis.gram,
        v: Some(basis.v_support.as_ref()),
        split: estimate,
        keep: estimate.scaled(KEEP),
        min_block: settings.min_block,
    };
    let pass = Pass {
        rows,
        settings,
        basis: &basis,
        timers: &timers,
        progress,
        saved: saved.as_ref(),
    };
    let (leaves, sums, stats) = pass.run(&ctx, &mut report)?;

    let t0 = Instant::now();
    let model = finalize(&leaves, sums, settings, &basis, image, progress)?;
    report.seconds.finalize = t0.elapsed().as_secs_f64();
    report_of_model(&mut report, &model, &timers, &stats);
    report.seconds.total = t_start.elapsed().as_secs_f64();
    Ok(Some((model, report)))
}

/// Stage 1: the global basis, loaded from the checkpoint or fitted to the cached sample grown
/// to `settings.sample_rows`; or why the attempt stops before the pass.
fn global_basis(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    image: &Image,
    progress: &(dyn Fn(Progress) + Sync),
    checkpoint: Option<&Checkpoint>,
    saved: Option<&Attempt<'_>>,
    cache: &mut Option<BasisCache>,
) -> Result<Result<GlobalBasis, Stop>, CompressError> {
    let eps2 = settings.tolerance * settings.tolerance;
    let energy = settings.energy_fraction();
    progress(Progress {
        stage: "global basis",
        done: cache.as_ref().map_or(0, BasisCache::sample_len),
        total: settings.sample_rows.min(image.active.len()),
    });
    // A basis whose sample is grown for N's stability (checked below) is not used: only its N
    // and history are read (`basis::fit` leaves the rest unfinished).
    let grows = |b: &GlobalBasis| {
        b.held_out
            && b.sample.len() < STABLE_SAMPLE_MAX
            && !n_is_stable(&b.n_by_sample, settings.n_stable)
    };
    // An attempt saved as stopped (its sample grew) needs nothing more than its verdict.
    if let Some(stop) = saved.and_then(Attempt::load_stop) {
        return Ok(Err(stop));
    }
    let (basis, fitted) = match saved.and_then(|a| a.load_basis(image.lights)) {
        Some(b) => (b, false),
        None => {
            let cache = cache
                .get_or_insert_with(|| BasisCache::new(&image.active, image.lights, settings.seed));
            // The bar counts sample rows fetched out of the sample being reached (it grows
            // with each doubling of the stability rule).
            let rows_done = |done: usize, total: usize| {
                progress(Progress {
                    stage: "global basis",
                    done,
                    total,
                })
            };
            let held_out = settings.energy.is_none();
            // Earlier attempts whose basis was loaded did not grow the cache: replay them, so
            // this fit starts where it would in an uninterrupted run.
            for rows in checkpoint.map(Checkpoint::take_replays).unwrap_or_default() {
                basis::fit(cache, source, rows, energy, held_out, &rows_done, &|_| {
                    false
                })?;
            }
            let used = |b: &GlobalBasis| !grows(b);
            let b = basis::fit(
                cache,
                source,
                settings.sample_rows,
                energy,
                held_out,
                &rows_done,
                &used,
            )?;
            (b, true)
        }
    };
    let verdict = SampleVerdict {
        loss2: basis.loss2_est,
        norm2: basis.norm2_est,
        held_out: basis.held_out,
        grows: grows(&basis),
    };
    let stop = stop_of(verdict, settings.energy.is_some(), eps2);
    if fitted && let Some(a) = saved {
        // A stopped attempt keeps only its verdict: its basis is never read again, as a
        // resume skips straight to the next sample.
        match stop {
            Some(s) => a.save_stop(s),
            None => a.save_basis(&basis),
        }
    }
    if let Some(s) = stop {
        return Ok(Err(s));
    }
    progress(Progress {
        stage: "global basis",
        done: basis.sample.len(),
        total: basis.sample.len(),
    });
    Ok(Ok(basis))
}

/// The report's fields that the global basis settles.
fn report_of_basis(
    image: &Image,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    cache: Option<&BasisCache>,
) -> CompressReport {
    let mut report = CompressReport {
        method: settings.method.to_string(),
        width: image.width,
        height: image.height,
        lights: image.lights,
        active_pixels: image.active.len(),
        tolerance: settings.tolerance,
        energy: settings.energy_fraction(),
        n_global: basis.n(),
        sample_rows: basis.sample.len(),
        n_by_sample: basis.n_by_sample.clone(),
        loss_estimated_on_held_out_rows: basis.held_out,
        norm_t_estimate: basis.norm2_est.sqrt(),
        global_loss_estimate: basis.loss2_est.sqrt(),
        global_pca_cost_per_pixel: basis.n() as f64,
        ..Default::default()
    };
    if let Some(c) = cache {
        report.seconds.global_basis_split = c.seconds.clone();
        report.flops.global_basis = c.flops.clone();
    }
    report
}

/// Stage 2: the §5.1 μ estimate on patches around sample pixels, loaded from the checkpoint or
/// measured against the estimated budget; `None` when `mu_centres` is 0.
#[expect(clippy::too_many_arguments, reason = "the stage's inputs")]
fn mu_stage(
    rows: &CachedRows<'_>,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    estimate: Budget,
    image: &Image,
    timers: &StageTimers,
    progress: &(dyn Fn(Progress) + Sync),
    saved: Option<&Attempt<'_>>,
) -> Result<Option<MuEstimate>, CompressError> {
    let Some(step) = basis.sample.len().checked_div(settings.mu_centres) else {
        return Ok(None);
    };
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
    let m = match saved.and_then(|a| a.load_mu()) {
        Some(m) => m,
        None => {
            // The patches' unsampled rows are kept for the pass over the tiles.
            rows.stash.keep(true);
            let m = estimate_mu(
                rows,
                basis,
                &centres,
                max_side,
                estimate,
                image.active.len(),
                timers,
            );
            rows.stash.keep(false);
            let m = m?;
            if let Some(a) = saved {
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
    Ok(Some(m))
}

/// Stage 4: the exact truncation of every leaf to the budget, and the model.
fn finalize(
    leaves: &[Leaf],
    sums: Sums,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    image: Image,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Model, CompressError> {
    progress(Progress {
        stage: "finalize",
        done: 0,
        total: 1,
    });
    let eps2 = settings.tolerance * settings.tolerance;
    let exact = budget::exact(&sums, eps2, settings.tolerance)?;
    let threshold =
        budget::final_threshold(&tails_of(leaves), exact).ok_or(CompressError::Factorization {
            what: "budget allocation (internal: the exact pass cannot meet its budget)",
        })?;
    let n_global = basis.n();
    let a = assemble(leaves, threshold, n_global);
    progress(Progress {
        stage: "finalize",
        done: 1,
        total: 1,
    });
    let rel_error = if sums.norm2 > 0.0 {
        ((sums.loss2 + a.loss2).max(0.0) / sums.norm2).sqrt()
    } else {
        0.0
    };
    let error = ErrorStats {
        norm_t: sums.norm2.sqrt(),
        global_loss: sums.loss2.sqrt(),
        block_loss: a.loss2.max(0.0).sqrt(),
        rel_error,
    };
    Ok(Model {
        width: image.width as u32,
        height: image.height as u32,
        cube: image.cube as u32,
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
        mask: image.mask,
        normal: Vec::new(),
    })
}

/// The report's fields that the model and the pass's timers settle.
fn report_of_model(
    report: &mut CompressReport,
    model: &Model,
    timers: &StageTimers,
    stats: &SplitStats,
) {
    let n_global = model.n_global as u64;
    report.seconds.rows = StageTimers::secs(&timers.rows);
    report.seconds.projection = StageTimers::secs(&timers.projection);
    report.flops.projection = timers
        .projection_flops
        .load(std::sync::atomic::Ordering::Relaxed) as f64;
    report.seconds.blocks = StageTimers::secs(&timers.blocks);
    report.mu_measured = stats.mean_mu();
    report.splits_tried = stats.splits_tried;
    report.splits_taken = stats.splits_taken;
    let blocks = &model.blocks;
    report.blocks = blocks.len();
    report.mean_n = blocks.iter().map(|b| b.n as f64).sum::<f64>() / blocks.len().max(1) as f64;
    report.max_n = blocks.iter().map(|b| b.n as usize).max().unwrap_or(0);
    report.cost_global_term = blocks.iter().map(|b| b.n as u64 * n_global).sum();
    report.cost_pixel_term = blocks.iter().map(|b| b.n as u64 * b.p as u64).sum();
    report.cost_total = model.cost_total();
    report.cost_per_pixel = model.cost_per_pixel();
    report.norm_t = model.error.norm_t;
    report.global_loss = model.error.global_loss;
    report.block_loss = model.error.block_loss;
    report.rel_error = model.error.rel_error;
}
