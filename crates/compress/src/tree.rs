//! Image-space blocks: the adaptive quadtree driven by the d-metric (paper §4.2, eqs. 19–23)
//! and the fixed square blocks of Nayar et al. 2004.

use faer::MatRef;

use crate::CompressError;
use crate::leaf::Leaf;
use crate::linalg::{FactorPath, Spectrum, factor, gather_rows};
use crate::rows::{Rect, TileData};

/// Cost of a block, paper eq. (19): `c = n (p + N)` multiply-adds per frame.
pub fn cost(n: usize, p: usize, n_global: usize) -> f64 {
    n as f64 * (p + n_global) as f64
}

/// `μ = Σ n_j / (r n)` (paper eq. 21): how much of the parent's dimensionality each of the `r`
/// children keeps; `None` for an all-zero parent (`n = 0`).
pub fn mu(n: usize, n_children: &[usize]) -> Option<f64> {
    if n == 0 || n_children.is_empty() {
        return None;
    }
    let sum: usize = n_children.iter().sum();
    Some(sum as f64 / (n_children.len() as f64 * n as f64))
}

/// The d-metric, paper eq. (23): `d = (1 − μ) n p + (1 − r μ) n N`, the cost saved by splitting
/// a block of `p` pixels and `n` vectors into `r = n_children.len()` equal children with
/// `n_j` vectors each. Split when `d > 0`. An all-zero block (`n = 0`) gives `d = 0`: it is never
/// split and costs nothing.
pub fn d_metric(n: usize, p: usize, n_children: &[usize], n_global: usize) -> f64 {
    let Some(mu) = mu(n, n_children) else {
        return 0.0;
    };
    let (n, p, r, big_n) = (n as f64, p as f64, n_children.len() as f64, n_global as f64);
    (1.0 - mu) * n * p + (1.0 - r * mu) * n * big_n
}

/// `c − c′` for children of any sizes `(n_j, p_j)` (partially masked blocks): eq. (22) with the
/// exact child costs. Equals [`d_metric`] when the children have `p / r` pixels each.
pub fn split_gain(n: usize, p: usize, children: &[(usize, usize)], n_global: usize) -> f64 {
    cost(n, p, n_global)
        - children
            .iter()
            .map(|&(nj, pj)| cost(nj, pj, n_global))
            .sum::<f64>()
}

/// What the quadtree evaluated, for the report.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct TreeStats {
    pub splits_tried: usize,
    pub splits_taken: usize,
    pub mu_sum: f64,
    pub mu_count: usize,
}

impl TreeStats {
    pub(crate) fn merge(&mut self, o: &TreeStats) {
        self.splits_tried += o.splits_tried;
        self.splits_taken += o.splits_taken;
        self.mu_sum += o.mu_sum;
        self.mu_count += o.mu_count;
    }
}

/// Per-pixel budgets and limits shared by every block of a pass.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BlockCtx<'a> {
    pub n_global: usize,
    /// `V_gᵀ V_g` of the stored basis, for the exact loss accounting of [`Leaf`].
    pub gram: &'a faer::Mat<f64>,
    /// Per-pixel squared-error budget the split decisions use.
    pub tau: f64,
    /// Per-pixel budget whose vectors a leaf keeps (`≤ tau`).
    pub tau_keep: f64,
    pub min_block: usize,
    pub path: FactorPath,
}

/// Children of `r`: each side of at least `2·min_block` is halved.
fn quadrants(r: Rect, min_block: usize) -> Vec<Rect> {
    let split = |len: u32| len as usize >= 2 * min_block;
    let xs: Vec<(u32, u32)> = if split(r.w) {
        let a = r.w.div_ceil(2);
        vec![(r.x0, a), (r.x0 + a, r.w - a)]
    } else {
        vec![(r.x0, r.w)]
    };
    let ys: Vec<(u32, u32)> = if split(r.h) {
        let a = r.h.div_ceil(2);
        vec![(r.y0, a), (r.y0 + a, r.h - a)]
    } else {
        vec![(r.y0, r.h)]
    };
    if xs.len() == 1 && ys.len() == 1 {
        return Vec::new();
    }
    let mut out = Vec::new();
    for &(y0, h) in &ys {
        for &(x0, w) in &xs {
            out.push(Rect { x0, y0, w, h });
        }
    }
    out
}

struct Node {
    rect: Rect,
    rows: Vec<usize>,
    spec: Spectrum,
    x: faer::Mat<f64>,
}

fn node(
    tile: &TileData,
    width: u32,
    rect: Rect,
    ctx: &BlockCtx<'_>,
) -> Result<Option<Node>, CompressError> {
    let rows: Vec<usize> = tile
        .pixels
        .iter()
        .enumerate()
        .filter(|&(_, &p)| rect.contains(p % width, p / width))
        .map(|(i, _)| i)
        .collect();
    if rows.is_empty() {
        return Ok(None);
    }
    let x = gather_rows(tile.x.as_ref(), &rows);
    let spec = factor(x.as_ref(), ctx.path)?;
    Ok(Some(Node {
        rect,
        rows,
        spec,
        x,
    }))
}

fn leaf_of(tile: &TileData, nd: Node, ctx: &BlockCtx<'_>) -> Leaf {
    let p = nd.rows.len();
    let k = nd.spec.smallest_n(ctx.tau_keep * p as f64);
    let pixels = nd.rows.iter().map(|&i| tile.pixels[i]).collect();
    Leaf::new(
        nd.rect,
        pixels,
        nd.x.as_ref(),
        &nd.spec,
        k,
        ctx.gram.as_ref(),
    )
}

/// Adaptive quadtree over one tile (paper §4.2). A block is split when `d = c − c′ > 0`, where
/// `c′` is the cost of its children *after their own best subdivision* (computed bottom-up,
/// down to `min_block`): with leaf children this is eq. (22) exactly, and looking further
/// down keeps a split that pays only two levels deeper, so the result is never worse than any
/// fixed block size the tree contains.
pub(crate) fn quadtree(
    tile: &TileData,
    width: u32,
    ctx: &BlockCtx<'_>,
) -> Result<(Vec<Leaf>, TreeStats), CompressError> {
    let mut stats = TreeStats::default();
    let Some(root) = node(tile, width, tile.rect, ctx)? else {
        return Ok((Vec::new(), stats));
    };
    let (_, mut leaves) = best_subtree(tile, width, root, ctx, &mut stats)?;
    leaves.sort_by_key(|l| (l.rect.y0, l.rect.x0));
    Ok((leaves, stats))
}

fn best_subtree(
    tile: &TileData,
    width: u32,
    nd: Node,
    ctx: &BlockCtx<'_>,
    stats: &mut TreeStats,
) -> Result<(f64, Vec<Leaf>), CompressError> {
    let p = nd.rows.len();
    let n = nd.spec.smallest_n(ctx.tau * p as f64);
    let c = cost(n, p, ctx.n_global);
    let kids = if n == 0 {
        Vec::new()
    } else {
        quadrants(nd.rect, ctx.min_block)
    };
    let mut children = Vec::new();
    for r in kids {
        if let Some(ch) = node(tile, width, r, ctx)? {
            children.push(ch);
        }
    }
    if children.is_empty() {
        return Ok((c, vec![leaf_of(tile, nd, ctx)]));
    }
    let nj: Vec<usize> = children
        .iter()
        .map(|ch| ch.spec.smallest_n(ctx.tau * ch.rows.len() as f64))
        .collect();
    stats.splits_tried += 1;
    if let Some(m) = mu(n, &nj) {
        stats.mu_sum += m;
        stats.mu_count += 1;
    }
    let mut c_split = 0.0;
    let mut leaves = Vec::new();
    for ch in children {
        let (cc, l) = best_subtree(tile, width, ch, ctx, stats)?;
        c_split += cc;
        leaves.extend(l);
    }
    if c - c_split > 0.0 {
        stats.splits_taken += 1;
        Ok((c_split, leaves))
    } else {
        Ok((c, vec![leaf_of(tile, nd, ctx)]))
    }
}

/// Fixed `b × b` blocks aligned to the image origin, within one tile (whose side is a
/// multiple of `b`).
pub(crate) fn fixed_blocks(
    tile: &TileData,
    width: u32,
    b: usize,
    ctx: &BlockCtx<'_>,
) -> Result<Vec<Leaf>, CompressError> {
    let mut leaves = Vec::new();
    let r = tile.rect;
    for y0 in (r.y0..r.y0 + r.h).step_by(b) {
        for x0 in (r.x0..r.x0 + r.w).step_by(b) {
            let rect = Rect {
                x0,
                y0,
                w: (b as u32).min(r.x0 + r.w - x0),
                h: (b as u32).min(r.y0 + r.h - y0),
            };
            if let Some(nd) = node(tile, width, rect, ctx)? {
                leaves.push(leaf_of(tile, nd, ctx));
            }
        }
    }
    Ok(leaves)
}

/// One leaf over all rows of `x` (global PCA), keeping the vectors for `tau_keep`.
pub(crate) fn single_leaf(
    rect: Rect,
    pixels: Vec<u32>,
    x: MatRef<'_, f64>,
    ctx: &BlockCtx<'_>,
) -> Result<Leaf, CompressError> {
    let spec = factor(x, ctx.path)?;
    let k = spec.smallest_n(ctx.tau_keep * pixels.len() as f64);
    Ok(Leaf::new(rect, pixels, x, &spec, k, ctx.gram.as_ref()))
}
