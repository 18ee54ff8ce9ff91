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
use crate::checkpoint::{Attempt, TileResult};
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

/// What the pass gives: every leaf, the exact sums over all rows and the split statistics.
pub(crate) type PassResult = (Vec<Leaf>, Sums, SplitStats);

/// What every part of the pass reads.
pub(crate) struct Pass<'a> {
    /// The rows: the sample's from the basis cache, the others from the source.
    pub rows: &'a CachedRows<'a>,
    pub settings: &'a CompressSettings,
    pub basis: &'a GlobalBasis,
    pub timers: &'a StageTimers,
    pub progress: &'a (dyn Fn(Progress) + Sync),
    /// The attempt's checkpoint, where there is one.
    pub saved: Option<&'a Attempt<'a>>,
}

impl Pass<'_> {
    /// Stage 3 with the budgets of `ctx`: the streamed pass of the adaptive and fixed-block
    /// methods, or the projection and clustering of global PCA and the clustering methods.
    pub(crate) fn run(
        &self,
        ctx: &BlockCtx<'_>,
        report: &mut CompressReport,
    ) -> Result<PassResult, CompressError> {
        match self.settings.method {
            Method::Adaptive | Method::Blocks(_) => self.streamed_stage(ctx, report),
            Method::Global | Method::Cpca(_) | Method::CpcaAdaptive | Method::ImageAdaptive => {
                self.clustered_stage(ctx, report)
            }
        }
    }

    /// The streamed pass with the estimated budget, repeated once with the exact budget
    /// where the leaves' spare vectors cannot meet it.
    fn streamed_stage(
        &self,
        ctx: &BlockCtx<'_>,
        report: &mut CompressReport,
    ) -> Result<PassResult, CompressError> {
        let tolerance = self.settings.tolerance;
        let t0 = Instant::now();
        let (leaves, sums, stats) = self.streamed(ctx)?;
        report.seconds.tiles = t0.elapsed().as_secs_f64();
        let exact = budget::exact(&sums, tolerance * tolerance, tolerance)?;
        if budget::final_threshold(&tails_of(&leaves), exact).is_some() {
            return Ok((leaves, sums, stats));
        }
        // The sample overestimated the budget: repeat with the exact one, which the final
        // truncation then meets by construction.
        report.second_pass = true;
        let t0 = Instant::now();
        let out = self.streamed(&exact_ctx(ctx, exact, report.active_pixels))?;
        report.seconds.tiles += t0.elapsed().as_secs_f64();
        Ok(out)
    }

    /// The bounded-memory pass: tiles in parallel, each projected and factored, only its
    /// leaves kept.
    fn streamed(&self, ctx: &BlockCtx<'_>) -> Result<PassResult, CompressError> {
        let (rows, settings) = (self.rows, self.settings);
        let store = self
            .saved
            .map(|a| a.leaves(ctx.split.tau(), ctx.keep.tau()));
        let tile = match settings.method {
            Method::Blocks(b) => b * settings.tile.div_ceil(b),
            _ => settings.tile,
        };
        let rects = tiles(rows.width(), rows.height(), tile);
        let width = rows.width() as u32;
        let f32_basis =
            (settings.tolerance >= F32_PROJECTION_MIN_TOLERANCE).then(|| BasisF32::new(self.basis));
        let per_tile: Vec<TileResult> = each_tile(rects.len(), self.progress, |i| {
            let rect = rects[i];
            let saved = store
                .as_ref()
                .and_then(|s| s.load_leaves(i, rect, width, ctx.n_global));
            if let Some(r) = saved {
                return Ok(r);
            }
            let td = project_tile(rows, rect, self.basis, self.timers, f32_basis.as_ref())?;
            let t0 = Instant::now();
            let (leaves, stats) = match settings.method {
                Method::Blocks(b) => (fixed_blocks(&td, width, b, ctx)?, SplitStats::default()),
                _ => quadtree(&td, width, ctx)?,
            };
            StageTimers::add(&self.timers.blocks, t0);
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

    /// Every row projected (in f64), then one block or the clusters, factored with the exact
    /// budget.
    fn clustered_stage(
        &self,
        ctx: &BlockCtx<'_>,
        report: &mut CompressReport,
    ) -> Result<PassResult, CompressError> {
        let (rows, settings) = (self.rows, self.settings);
        let tolerance = settings.tolerance;
        let t0 = Instant::now();
        let all = self.project_all()?;
        report.seconds.tiles = t0.elapsed().as_secs_f64();
        let exact = budget::exact(&all.sums, tolerance * tolerance, tolerance)?;
        let ctx = exact_ctx(ctx, exact, report.active_pixels);
        let t0 = Instant::now();
        (self.progress)(Progress {
            stage: "clustering",
            done: 0,
            total: 1,
        });
        let width = rows.width() as u32;
        let (x, pixels) = (all.x.as_ref(), &all.pixels);
        let (iters, seed) = (settings.cpca_iterations, settings.seed);
        let (leaves, stats) = match settings.method {
            Method::Global => {
                let full = Rect {
                    x0: 0,
                    y0: 0,
                    w: width,
                    h: rows.height() as u32,
                };
                let leaf = single_leaf(full, pixels.clone(), x, &ctx)?;
                (vec![leaf], SplitStats::default())
            }
            Method::Cpca(k) => {
                let leaves = cpca::cpca(x, pixels, width, k, iters, &ctx, seed)?;
                (leaves, SplitStats::default())
            }
            _ => {
                let initial = settings.cpca_initial;
                cpca::cpca_adaptive(x, pixels, width, initial, iters, &ctx, seed)?
            }
        };
        (self.progress)(Progress {
            stage: "clustering",
            done: 1,
            total: 1,
        });
        report.seconds.clustering = t0.elapsed().as_secs_f64();
        Ok((leaves, all.sums, stats))
    }

    /// Every tile projected in f64 and the tiles' rows concatenated in tile order.
    fn project_all(&self) -> Result<Projected, CompressError> {
        let rows = self.rows;
        let store = self.saved.map(|a| a.projected());
        let rects: Vec<Rect> = tiles(rows.width(), rows.height(), self.settings.tile);
        let width = rows.width() as u32;
        let n = self.basis.n();
        let parts: Vec<ProjectedTile> = each_tile(rects.len(), self.progress, |i| {
            let rect = rects[i];
            let saved = store
                .as_ref()
                .and_then(|s| s.load_projected(i, rect, width, n));
            if let Some(t) = saved {
                return Ok(t);
            }
            let t = project_tile(rows, rect, self.basis, self.timers, None)?;
            if let Some(s) = &store {
                s.save_projected(i, &t);
            }
            Ok(t)
        })?;
        let p: usize = parts.iter().map(|t| t.pixels.len()).sum();
        let mut x = Mat::<f64>::zeros(p, n);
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
}

/// `ctx` with the exact budget `exact` spread evenly over the `active` pixels, for the split
/// decisions and the kept vectors alike.
fn exact_ctx<'a>(ctx: &BlockCtx<'a>, exact: f64, active: usize) -> BlockCtx<'a> {
    let per_pixel = budget::exact_per_pixel(exact, active);
    BlockCtx {
        split: per_pixel,
        keep: per_pixel,
        ..*ctx
    }
}

/// Every active row projected: `X` (P × N) with its pixels.
struct Projected {
    pixels: Vec<u32>,
    x: Mat<f64>,
    sums: Sums,
}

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
