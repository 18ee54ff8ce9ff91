//! Clustered PCA (Sloan et al. 2003) and the paper's adaptive binary CPCA (§5.2, r = 2).
//!
//! Clusters are linear subspaces of the projected rows `X` (no mean term: the renderer's blocks
//! are `U W` only). A row goes to the cluster whose `m` leading right singular vectors
//! reconstruct it best (largest `‖V_cᵀ x‖²`); every cluster shares one `m` while clustering, as in
//! Sloan et al., and is then factored to the error budget like any block.

use faer::{Mat, MatRef};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use crate::CompressError;
use crate::dense::{gather_rows, matmul};
use crate::factor::{FactorPath, Spectrum, factor, factor_leading, value_tails};
use crate::leaf::{BlockCtx, Leaf};
use crate::metric::{SplitStats, cost};
use crate::tile::Rect;

/// Reassignment sweeps refining each binary split (each costs a factorisation of both halves).
const SPLIT_SWEEPS: usize = 2;

/// Rows scored per parallel task during reassignment.
const SCORE_CHUNK: usize = 1024;

/// `N × m` orthonormal leading right singular vectors of the rows `x` with spectrum `spec`.
fn right_basis(x: MatRef<'_, f64>, spec: &Spectrum, m: usize) -> Mat<f64> {
    let m = spec.sigma.iter().take(m).filter(|&&s| s > 0.0).count();
    let w = spec.coefficients(x, m);
    Mat::from_fn(x.ncols(), m, |i, j| w[(j, i)] / spec.sigma[j])
}

/// Assigns each of `rows` to the basis in `bases` that captures most of its energy.
fn assign(x: MatRef<'_, f64>, rows: &[usize], bases: &[Mat<f64>]) -> Vec<usize> {
    let total: usize = bases.iter().map(|b| b.ncols()).sum();
    let n = x.ncols();
    let mut all = Mat::<f64>::zeros(n, total.max(1));
    let mut starts = Vec::with_capacity(bases.len());
    let mut c0 = 0;
    for b in bases {
        starts.push(c0);
        all.as_mut()
            .subcols_mut(c0, b.ncols())
            .copy_from(b.as_ref());
        c0 += b.ncols();
    }
    rows.par_chunks(SCORE_CHUNK)
        .flat_map_iter(|chunk| {
            let xc = gather_rows(x, chunk);
            let s = matmul(xc.as_ref(), all.as_ref());
            (0..chunk.len())
                .map(|i| {
                    let mut best = (0usize, -1.0f64);
                    for (c, b) in bases.iter().enumerate() {
                        let e: f64 = (0..b.ncols()).map(|j| s[(i, starts[c] + j)].powi(2)).sum();
                        if e > best.1 {
                            best = (c, e);
                        }
                    }
                    best.0
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

fn groups(rows: &[usize], labels: &[usize], k: usize) -> Vec<Vec<usize>> {
    let mut g = vec![Vec::new(); k];
    for (&r, &c) in rows.iter().zip(labels) {
        g[c].push(r);
    }
    g.retain(|v| !v.is_empty());
    g
}

/// Bases (with common size `m`, or each cluster's own budgeted `n` when `m` is `None`) of the
/// clusters; also returns the mean budgeted dimensionality.
fn bases_of(
    x: MatRef<'_, f64>,
    clusters: &[Vec<usize>],
    m: Option<usize>,
    ctx: &BlockCtx<'_>,
) -> Result<(Vec<Mat<f64>>, f64), CompressError> {
    let specs: Vec<(Mat<f64>, Spectrum)> = clusters
        .par_iter()
        .map(|rows| {
            let xc = gather_rows(x, rows);
            let spec = factor(xc.as_ref(), FactorPath::Auto)?;
            Ok((xc, spec))
        })
        .collect::<Result<_, CompressError>>()?;
    let mean_n = specs
        .iter()
        .zip(clusters)
        .map(|((_, s), rows)| ctx.split.vectors(&s.tails, rows.len()) as f64)
        .sum::<f64>()
        / clusters.len().max(1) as f64;
    let bases = specs
        .iter()
        .zip(clusters)
        .map(|((xc, s), rows)| {
            let mm = m
                .unwrap_or_else(|| ctx.split.vectors(&s.tails, rows.len()))
                .max(1);
            right_basis(xc.as_ref(), s, mm)
        })
        .collect();
    Ok((bases, mean_n))
}

/// Sloan-style clustering of `rows` into at most `k` clusters.
fn cluster(
    x: MatRef<'_, f64>,
    rows: &[usize],
    k: usize,
    iters: usize,
    ctx: &BlockCtx<'_>,
    seed: u64,
) -> Result<Vec<Vec<usize>>, CompressError> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut nonzero: Vec<usize> = rows
        .iter()
        .copied()
        .filter(|&r| x.row(r).norm_max() > 0.0)
        .collect();
    if nonzero.is_empty() || k <= 1 {
        return Ok(vec![rows.to_vec()]);
    }
    nonzero.shuffle(&mut rng);
    // Seeds: distinct random rows, each a one-dimensional subspace.
    let mut bases: Vec<Mat<f64>> = nonzero
        .iter()
        .take(k)
        .map(|&r| {
            let norm = x.row(r).norm_l2();
            Mat::from_fn(x.ncols(), 1, |i, _| x[(r, i)] / norm)
        })
        .collect();
    let mut clusters = groups(rows, &assign(x, rows, &bases), bases.len());
    // Two sweeps of one-dimensional (spherical k-means) clustering, then `iters` sweeps with the
    // common dimensionality the budget asks for.
    let mut m = 1;
    for it in 0..2 + iters {
        let (b, mean_n) = bases_of(x, &clusters, Some(m), ctx)?;
        bases = b;
        let next = groups(rows, &assign(x, rows, &bases), bases.len());
        let same = next == clusters;
        clusters = next;
        if it >= 1 {
            m = (mean_n.round() as usize).max(1);
        }
        if same && it >= 2 {
            break;
        }
    }
    Ok(clusters)
}

fn bounding(pixels: &[u32], width: u32) -> Rect {
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for &p in pixels {
        let (x, y) = (p % width, p / width);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if pixels.is_empty() {
        return Rect::default();
    }
    Rect {
        x0,
        y0,
        w: x1 - x0 + 1,
        h: y1 - y0 + 1,
    }
}

fn leaf_of(
    x: MatRef<'_, f64>,
    pixels: &[u32],
    rows: &mut [usize],
    width: u32,
    ctx: &BlockCtx<'_>,
) -> Result<Leaf, CompressError> {
    rows.sort_unstable();
    let xc = gather_rows(x, rows);
    let spec = factor_leading(xc.as_ref(), ctx.keep.allowance(rows.len()))?;
    let px: Vec<u32> = rows.iter().map(|&r| pixels[r]).collect();
    let k = ctx.keep.vectors(&spec.tails, rows.len());
    Ok(Leaf::new(
        bounding(&px, width),
        px,
        xc.as_ref(),
        &spec,
        k,
        ctx.gram,
        ctx.gram.quad_sum(xc.as_ref()),
    ))
}

/// CPCA with `k` clusters over all rows of `x` (`pixels[i]` is row `i`'s pixel).
pub(crate) fn cpca(
    x: MatRef<'_, f64>,
    pixels: &[u32],
    width: u32,
    k: usize,
    iters: usize,
    ctx: &BlockCtx<'_>,
    seed: u64,
) -> Result<Vec<Leaf>, CompressError> {
    let rows: Vec<usize> = (0..x.nrows()).collect();
    let clusters = cluster(x, &rows, k, iters, ctx, seed)?;
    clusters
        .into_par_iter()
        .map(|mut c| leaf_of(x, pixels, &mut c, width, ctx))
        .collect()
}

/// Splits a cluster in two: signs of the second principal coordinate, refined by two-subspace
/// reassignment with `m = ⌈n/2⌉` vectors each.
fn split_two(
    x: MatRef<'_, f64>,
    rows: &[usize],
    spec: &Spectrum,
    n: usize,
    iters: usize,
    ctx: &BlockCtx<'_>,
) -> Result<Vec<Vec<usize>>, CompressError> {
    let col = if spec.sigma.len() > 1 && spec.sigma[1] > 0.0 {
        1
    } else {
        0
    };
    let u = spec.u.as_ref();
    let mut labels: Vec<usize> = (0..rows.len())
        .map(|i| usize::from(u[(i, col)] < 0.0))
        .collect();
    if col == 0 {
        // Rank one: split at the median of the first coordinate.
        let mut v: Vec<f64> = (0..rows.len()).map(|i| u[(i, 0)]).collect();
        v.sort_by(f64::total_cmp);
        let med = v[v.len() / 2];
        labels = (0..rows.len())
            .map(|i| usize::from(u[(i, 0)] < med))
            .collect();
    }
    let mut halves = groups(rows, &labels, 2);
    let m = n.div_ceil(2).max(1);
    for _ in 0..iters {
        if halves.len() < 2 {
            break;
        }
        let (bases, _) = bases_of(x, &halves, Some(m), ctx)?;
        let next = groups(rows, &assign(x, rows, &bases), 2);
        if next == halves {
            break;
        }
        halves = next;
    }
    Ok(halves)
}

/// Adaptive binary CPCA (paper §5.2): CPCA with a few clusters, then split each cluster in two
/// while the d-metric (r = 2) says splitting pays, judging each split by its halves' own best
/// subdivision (bottom-up, as the quadtree does).
pub(crate) fn cpca_adaptive(
    x: MatRef<'_, f64>,
    pixels: &[u32],
    width: u32,
    initial: usize,
    iters: usize,
    ctx: &BlockCtx<'_>,
    seed: u64,
) -> Result<(Vec<Leaf>, SplitStats), CompressError> {
    let rows: Vec<usize> = (0..x.nrows()).collect();
    let mut stats = SplitStats::default();
    let mut done: Vec<Vec<usize>> = Vec::new();
    for c in cluster(x, &rows, initial, iters, ctx, seed)? {
        let (_, parts) = best_split(x, c, iters, ctx, &mut stats)?;
        done.extend(parts);
    }
    let leaves = done
        .into_par_iter()
        .map(|mut c| leaf_of(x, pixels, &mut c, width, ctx))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((leaves, stats))
}

/// Best binary subdivision of the cluster `c` (rows of `x`): its cost and its parts.
fn best_split(
    x: MatRef<'_, f64>,
    c: Vec<usize>,
    iters: usize,
    ctx: &BlockCtx<'_>,
    stats: &mut SplitStats,
) -> Result<(f64, Vec<Vec<usize>>), CompressError> {
    let min_size = (ctx.min_block * ctx.min_block).max(1);
    let xc = gather_rows(x, &c);
    let spec = factor(xc.as_ref(), FactorPath::Auto)?;
    let p = c.len();
    let n = ctx.split.vectors(&spec.tails, p);
    let c_here = cost(n, p, ctx.n_global);
    if n == 0 || p < 2 * min_size {
        return Ok((c_here, vec![c]));
    }
    let local: Vec<usize> = (0..p).collect();
    let halves = split_two(xc.as_ref(), &local, &spec, n, iters.min(SPLIT_SWEEPS), ctx)?;
    drop(xc);
    if halves.len() < 2 || halves.iter().any(|h| h.len() < min_size) {
        return Ok((c_here, vec![c]));
    }
    let halves: Vec<Vec<usize>> = halves
        .into_iter()
        .map(|h| h.into_iter().map(|i| c[i]).collect())
        .collect();
    let mut nj = Vec::new();
    for h in &halves {
        let xh = gather_rows(x, h);
        nj.push(ctx.split.vectors(&value_tails(xh.as_ref())?, h.len()));
    }
    stats.tried(n, &nj);
    let mut c_split = 0.0;
    let mut parts = Vec::new();
    for h in halves {
        let (cc, pp) = best_split(x, h, iters, ctx, stats)?;
        c_split += cc;
        parts.extend(pp);
    }
    if c_here - c_split > 0.0 {
        stats.splits_taken += 1;
        Ok((c_split, parts))
    } else {
        Ok((c_here, vec![c]))
    }
}
