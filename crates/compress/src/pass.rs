//! The pass over the tiles: every tile's rows fetched and projected in parallel, then factored
//! into blocks tile by tile (adaptive quadtree, fixed blocks) or gathered for the clustering
//! methods, each finished tile saved in the checkpoint.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use faer::Mat;
use rayon::prelude::*;

use crate::basis::GlobalBasis;
use crate::budget::Sums;
use crate::checkpoint::{TileResult, Tiles};
use crate::fixed::fixed_blocks;
use crate::leaf::{BlockCtx, Leaf};
use crate::metric::SplitStats;
use crate::project::{BasisF32, F32_PROJECTION_MIN_TOLERANCE, project_tile};
use crate::report::StageTimers;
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
