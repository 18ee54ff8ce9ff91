//! The pass over the tiles (stage 3 of [`crate::compress`]): every tile's rows fetched and
//! projected in parallel, then factored into blocks tile by tile (adaptive quadtree, fixed
//! blocks) or gathered for global PCA and the clustering methods, each finished tile saved in
//! the checkpoint.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use faer::Mat;
use rayon::prelude::*;

use crate::basis::GlobalBasis;
use crate::budget::{self, Sums};
use crate::checkpoint::{Attempt, TileResult, Tiles};
use crate::cpca;
use crate::fixed::{fixed_blocks, single_leaf};
use crate::leaf::{BlockCtx, Leaf, tails_of};
use crate::metric::SplitStats;
use crate::project::{BasisF32, F32_PROJECTION_MIN_TOLERANCE, project_tile};
use crate::report::{CompressReport, StageTimers};
use crate::row_cache::CachedRows;
use crate::tile::{ProjectedTile, Rect, tiles};
use crate::tree::quadtree;
use crate::{CompressError, CompressSettings, Method, Progress, TransportSource};

/// What the streamed pass gives: every tile's leaves, the exact sums over all rows and the
/// split statistics.
pub(crate) type Streamed = (Vec<Leaf>, Sums, SplitStats);

/// Runs `f` on every tile index in parallel, reporting each finished tile as progress of the
/// `tiles` stage; results in tile order (an error is that of one failing tile).
fn each_tile<R: Send>(
    count: usize,
    progress: &(dyn Fn(Progress) + Sync),
    f: impl Fn(usize) -> Result<R, CompressError> + Sync,
) -> Result<Vec<R>, CompressError> {
    let done = AtomicUsize::new(0);
    progress(Progress {
        stage: "tiles",
        done: 0,
        total: count,
    });
    (0..count)
        .into_par_iter()
        .map(|i| {
            let r = f(i)?;
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(Progress {
                stage: "tiles",
                done: d,
                total: count,
            });
            Ok(r)
        })
        .collect()
}

/// The bounded-memory pass of the adaptive and fixed-block methods: tiles in parallel, each
/// projected and factored, only its leaves kept.
pub(crate) fn streamed(
    source: &CachedRows<'_>,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    ctx: &BlockCtx<'_>,
    timers: &StageTimers,
    progress: &(dyn Fn(Progress) + Sync),
    store: Option<Tiles<'_>>,
) -> Result<Streamed, CompressError> {
    let tile = match settings.method {
        Method::Blocks(b) => b * settings.tile.div_ceil(b),
        _ => settings.tile,
    };
    let rects = tiles(source.width(), source.height(), tile);
    let width = source.width() as u32;
    let f32_basis =
        (settings.tolerance >= F32_PROJECTION_MIN_TOLERANCE).then(|| BasisF32::new(basis));
    let per_tile: Vec<TileResult> = each_tile(rects.len(), progress, |i| {
        let rect = rects[i];
        let saved = store
            .as_ref()
            .and_then(|s| s.load_leaves(i, rect, width, ctx.n_global));
        if let Some(r) = saved {
            return Ok(r);
        }
        let td = project_tile(source, rect, basis, timers, f32_basis.as_ref())?;
        let t0 = Instant::now();
        let (leaves, stats) = match settings.method {
            Method::Blocks(b) => (fixed_blocks(&td, width, b, ctx)?, SplitStats::default()),
            _ => quadtree(&td, width, ctx)?,
        };
        StageTimers::add(&timers.blocks, t0);
        let sums = Sums {
            norm2: td.norm2,
            loss2: td.loss2,
        };
        let r = (leaves, sums, stats);
        if let Some(s) = &store {
            s.save_leaves(i, rect, &r);
        }
        Ok(r)
    })?;
    let mut leaves = Vec::new();
    let mut sums = Sums::default();
    let mut stats = SplitStats::default();
    for (l, s, st) in per_tile {
        leaves.extend(l);
        sums.add(s);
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

/// The pass of the clustering methods: every tile projected in f64 and the tiles' rows
/// concatenated in tile order.
pub(crate) fn project_all(
    source: &CachedRows<'_>,
    tile: usize,
    basis: &GlobalBasis,
    timers: &StageTimers,
    progress: &(dyn Fn(Progress) + Sync),
    store: Option<Tiles<'_>>,
) -> Result<Projected, CompressError> {
    let rects: Vec<Rect> = tiles(source.width(), source.height(), tile);
    let width = source.width() as u32;
    let parts: Vec<ProjectedTile> = each_tile(rects.len(), progress, |i| {
        let rect = rects[i];
        let saved = store
            .as_ref()
            .and_then(|s| s.load_projected(i, rect, width, basis.n()));
        if let Some(t) = saved {
            return Ok(t);
        }
        let t = project_tile(source, rect, basis, timers, None)?;
        if let Some(s) = &store {
            s.save_projected(i, &t);
        }
        Ok(t)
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
        sums.add(Sums {
            norm2: t.norm2,
            loss2: t.loss2,
        });
    }
    Ok(Projected { pixels, x, sums })
}

/// Stage 3 of the adaptive and fixed-block methods: the streamed pass with the estimated
/// budget, repeated once with the exact budget where the leaves' spare vectors cannot meet it.
#[expect(
    clippy::too_many_arguments,
    reason = "the stage's inputs and its report"
)]
pub(crate) fn streamed_stage(
    rows: &CachedRows<'_>,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    ctx: &BlockCtx<'_>,
    timers: &StageTimers,
    progress: &(dyn Fn(Progress) + Sync),
    saved: Option<&Attempt<'_>>,
    report: &mut CompressReport,
) -> Result<(Vec<Leaf>, Sums, SplitStats), CompressError> {
    let eps2 = settings.tolerance * settings.tolerance;
    let active = report.active_pixels;
    let pass = |ctx: &BlockCtx<'_>| {
        let store = saved.map(|a| a.leaves(ctx.split.tau(), ctx.keep.tau()));
        streamed(rows, settings, basis, ctx, timers, progress, store)
    };
    let t0 = Instant::now();
    let (leaves, sums, stats) = pass(ctx)?;
    report.seconds.tiles = t0.elapsed().as_secs_f64();
    let exact = budget::exact(&sums, eps2, settings.tolerance)?;
    if budget::final_threshold(&tails_of(&leaves), exact).is_some() {
        return Ok((leaves, sums, stats));
    }
    // The sample overestimated the budget: repeat with the exact one, which the final
    // truncation then meets by construction.
    report.second_pass = true;
    let per_pixel = budget::exact_per_pixel(exact, active);
    let exact_ctx = BlockCtx {
        split: per_pixel,
        keep: per_pixel,
        ..*ctx
    };
    let t0 = Instant::now();
    let out = pass(&exact_ctx)?;
    report.seconds.tiles += t0.elapsed().as_secs_f64();
    Ok(out)
}

/// Stage 3 of global PCA and the clustering methods: every row projected, then one block or
/// the clusters, factored with the exact budget.
#[expect(
    clippy::too_many_arguments,
    reason = "the stage's inputs and its report"
)]
pub(crate) fn clustered_stage(
    rows: &CachedRows<'_>,
    settings: &CompressSettings,
    basis: &GlobalBasis,
    ctx: &BlockCtx<'_>,
    timers: &StageTimers,
    progress: &(dyn Fn(Progress) + Sync),
    saved: Option<&Attempt<'_>>,
    report: &mut CompressReport,
) -> Result<(Vec<Leaf>, Sums, SplitStats), CompressError> {
    let eps2 = settings.tolerance * settings.tolerance;
    let active = report.active_pixels;
    let t0 = Instant::now();
    let store = saved.map(|a| a.projected());
    let all = project_all(rows, settings.tile, basis, timers, progress, store)?;
    report.seconds.tiles = t0.elapsed().as_secs_f64();
    let exact = budget::exact(&all.sums, eps2, settings.tolerance)?;
    let per_pixel = budget::exact_per_pixel(exact, active);
    let exact_ctx = BlockCtx {
        split: per_pixel,
        keep: per_pixel,
        ..*ctx
    };
    let t0 = Instant::now();
    progress(Progress {
        stage: "clustering",
        done: 0,
        total: 1,
    });
    let width = rows.width() as u32;
    let (x, pixels) = (all.x.as_ref(), &all.pixels);
    let (leaves, stats) = match settings.method {
        Method::Global => {
            let full = Rect {
                x0: 0,
                y0: 0,
                w: width,
                h: rows.height() as u32,
            };
            let leaf = single_leaf(full, pixels.clone(), x, &exact_ctx)?;
            (vec![leaf], SplitStats::default())
        }
        Method::Cpca(k) => {
            let (iters, seed) = (settings.cpca_iterations, settings.seed);
            let leaves = cpca::cpca(x, pixels, width, k, iters, &exact_ctx, seed)?;
            (leaves, SplitStats::default())
        }
        _ => cpca::cpca_adaptive(
            x,
            pixels,
            width,
            settings.cpca_initial,
            settings.cpca_iterations,
            &exact_ctx,
            settings.seed,
        )?,
    };
    progress(Progress {
        stage: "clustering",
        done: 1,
        total: 1,
    });
    report.seconds.clustering = t0.elapsed().as_secs_f64();
    Ok((leaves, all.sums, stats))
}
