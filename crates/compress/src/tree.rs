//! Image-space blocks: the adaptive quadtree driven by the d-metric (paper §4.2, eqs. 19–23)
//! and the fixed square blocks of Nayar et al. 2004.

use faer::MatRef;

use crate::CompressError;
use crate::leaf::Leaf;
use crate::linalg::{
    FactorPath, Spectrum, col_slice, col_slice_mut, energies, energy_tails, factor, factor_leading,
    factor_rows, factor_to, matmul, smallest_n,
};
use crate::rows::{Rect, TileData, TileX};
use std::borrow::Cow;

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
    pub gram: &'a crate::basis::BasisGram,
    /// The stored basis on its support (`V_g[support, :]`), for the exact errors of leaves
    /// whose tile kept its rows ([`crate::rows::TileData::rows`]).
    pub v: Option<MatRef<'a, f64>>,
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

/// Blocks with more pixels than this are factored from their children's leading components
/// (see `merged` in this module) instead of from their rows.
pub const MERGE_MIN: usize = 64;

/// A child passes its parent the components it needs for a per-pixel budget this many times
/// smaller than the one leaves keep: what it leaves out (at most this fraction of the keep
/// budget, per level) only loosens the parent's tails, never the exact accounting. 0.1 rather
/// than 0.02: the merges of the default scene (256², R = 32) took 9.2 instead of 14.5
/// thread-seconds for 0.04 % more multiply-adds per pixel. 0.125 with the leaves' `KEEP` of
/// 0.5 (a merge budget of 1/16 of the estimated per-pixel one, where 0.1 with 0.25 was 1/40):
/// the 32 × 32 merges, whose eigen problems grow with the cube of the rows their children
/// stack, were 1.9 of the default scene's 6.3 quadtree thread-seconds; see the README for the
/// cost of each setting.
pub const MERGE_DELTA: f64 = 0.125;

struct Node {
    rect: Rect,
    rows: Vec<usize>,
    spec: Spectrum,
    /// The block's rows of `X`, for the nodes factored from them (a merged node's are only
    /// gathered if it becomes a leaf that needs them, [`leaf_of`]).
    x: Option<faer::Mat<f64>>,
    /// `U_kᵀ X` for the first `k` vectors the parent merges (`k × N`).
    w: faer::Mat<f64>,
}

/// A tile's `X` pixel by pixel for its blocks: each pixel's row contiguous, with its largest
/// magnitude and its squared norm.
///
/// A block's rows gathered from a column-major `X` (`p × N`) read `N` columns 32 KB apart for
/// every 2 × 2 block, each read a cache miss: a quarter of the default scene's quadtree time.
/// From rows stored contiguously they are `p` streams. The f32 route's projection writes `X`
/// row-major ([`TileX::Rows`]), which is read in place; the f64 route's column-major `X` is
/// copied once, by 64 × 64 tiles. A merged block ([`merged`]) reads no rows at all: it needs
/// only its energy, the sum of its rows' squared norms.
pub(crate) struct PixelRows<'a> {
    /// `p · N`, row-major.
    data: Cow<'a, [f64]>,
    n: usize,
    max: Cow<'a, [f64]>,
    norm2: Cow<'a, [f64]>,
}

impl<'a> PixelRows<'a> {
    pub(crate) fn of(tile: &'a TileData) -> PixelRows<'a> {
        let (p, n) = (tile.x.view().nrows(), tile.x.view().ncols());
        match &tile.x {
            TileX::Rows {
                data, max, norm2, ..
            } => PixelRows {
                data: Cow::Borrowed(data),
                n,
                max: Cow::Borrowed(max),
                norm2: Cow::Borrowed(norm2),
            },
            TileX::Columns(m) => {
                let mut d = vec![0.0; p * n];
                const T: usize = 64;
                for i0 in (0..p).step_by(T) {
                    let i1 = (i0 + T).min(p);
                    for j in 0..n {
                        let from = &col_slice(m.col(j))[i0..i1];
                        for (i, &v) in (i0..i1).zip(from) {
                            d[i * n + j] = v;
                        }
                    }
                }
                let (max, norm2) = if n == 0 {
                    (vec![0.0; p], vec![0.0; p])
                } else {
                    d.chunks_exact(n)
                        .map(|r| {
                            let m = r.iter().fold(0.0f64, |m, &v| m.max(v.abs()));
                            (m, r.iter().map(|&v| v * v).sum::<f64>())
                        })
                        .unzip()
                };
                PixelRows {
                    data: Cow::Owned(d),
                    n,
                    max: Cow::Owned(max),
                    norm2: Cow::Owned(norm2),
                }
            }
        }
    }

    fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.n..(i + 1) * self.n]
    }

    /// The rows `rows` of `X` (`rows.len() × N`, column-major), eight at a time.
    fn gather(&self, rows: &[usize]) -> faer::Mat<f64> {
        const B: usize = 8;
        let mut out = faer::Mat::<f64>::zeros(rows.len(), self.n);
        for (b, block) in rows.chunks(B).enumerate() {
            let src: Vec<&[f64]> = block.iter().map(|&r| self.row(r)).collect();
            for j in 0..self.n {
                let to = &mut col_slice_mut(out.as_mut().col_mut(j))[b * B..b * B + block.len()];
                for (t, s) in to.iter_mut().zip(&src) {
                    *t = s[j];
                }
            }
        }
        out
    }

    /// Whether every entry of the rows is zero.
    fn zero(&self, rows: &[usize]) -> bool {
        rows.iter().all(|&i| self.max[i] == 0.0)
    }

    /// `‖X_rows‖²`, summed in row order.
    fn energy(&self, rows: &[usize]) -> f64 {
        rows.iter().map(|&i| self.norm2[i]).sum()
    }
}

fn rows_in(tile: &TileData, width: u32, rect: Rect) -> Vec<usize> {
    tile.pixels
        .iter()
        .enumerate()
        .filter(|&(_, &p)| rect.contains(p % width, p / width))
        .map(|(i, _)| i)
        .collect()
}

/// How many vectors of a block of `p` pixels its parent merges: those for a per-pixel budget
/// [`MERGE_DELTA`] times the one its leaves keep.
fn merge_count(spec: &Spectrum, p: usize, ctx: &BlockCtx<'_>) -> usize {
    spec.smallest_n(MERGE_DELTA * ctx.tau_keep * p as f64)
}

/// `U_kᵀ X` for the vectors a parent merges.
fn merge_rows(spec: &Spectrum, x: MatRef<'_, f64>, p: usize, ctx: &BlockCtx<'_>) -> faer::Mat<f64> {
    spec.coefficients(x, merge_count(spec, p, ctx))
}

fn node(
    tile: &TileData,
    px: &PixelRows,
    width: u32,
    rect: Rect,
    ctx: &BlockCtx<'_>,
) -> Result<Option<Node>, CompressError> {
    let rows = rows_in(tile, width, rect);
    if rows.is_empty() {
        return Ok(None);
    }
    direct(px, rect, rows, ctx).map(Some)
}

/// Blocks of at most this many pixels (and no more than `N`) that the quadtree factors from
/// their own rows take [`factor_rows`]: the Gram route on the rows in place. Both routes timed
/// three times on every small block of the default scene in one run: 11.6 against 33.8 µs for
/// its 10 559 blocks of 4 pixels, 24.6 against 41.2 µs at 8, but 96 against 84 µs at 16 and
/// 2.9 against 0.7 ms at 64, where faer's vectorised products win.
const ROWS_ROUTE_MAX: usize = 8;

/// A block below [`MERGE_MIN`] factored from its own rows, with the coefficients its parent
/// merges ([`merge_rows`]) and its gathered rows where the route needed them.
#[expect(clippy::type_complexity, reason = "a private helper's three results")]
fn factor_small(
    px: &PixelRows<'_>,
    rows: &[usize],
    ctx: &BlockCtx<'_>,
) -> Result<(Spectrum, faer::Mat<f64>, Option<faer::Mat<f64>>), CompressError> {
    let (p, n) = (rows.len(), px.n);
    if ctx.path != FactorPath::Svd && p <= ROWS_ROUTE_MAX && p <= n {
        let slices: Vec<&[f64]> = rows.iter().map(|&r| px.row(r)).collect();
        let scale = rows.iter().fold(0.0f64, |m, &r| m.max(px.max[r]));
        if let Some((spec, w)) = factor_rows(&slices, scale)? {
            let k = merge_count(&spec, p, ctx);
            let w = faer::Mat::from_fn(k, n, |r, j| w[r * n + j]);
            return Ok((spec, w, None));
        }
    }
    let x = px.gather(rows);
    let spec = factor(x.as_ref(), ctx.path)?;
    let w = merge_rows(&spec, x.as_ref(), p, ctx);
    Ok((spec, w, Some(x)))
}

/// A node factored from its own rows, with nothing for a parent to merge.
fn direct(
    px: &PixelRows,
    rect: Rect,
    rows: Vec<usize>,
    ctx: &BlockCtx<'_>,
) -> Result<Node, CompressError> {
    let x = px.gather(&rows);
    let spec = factor(x.as_ref(), ctx.path)?;
    let w = faer::Mat::zeros(0, x.ncols());
    Ok(Node {
        rect,
        rows,
        spec,
        x: Some(x),
        w,
    })
}

/// A node factored from its children: with `X_j ≈ U_j W_j` (each child's first `k_j`
/// vectors, `U_j` orthonormal, residual `R_j ⟂ U_j`), the parent's rows are `X = B Z + R` with
/// `B = blockdiag(U_j)` orthonormal and `Z` the stacked `W_j`, so `XᵀX = ZᵀZ + RᵀR`. The SVD
/// `Z = U_Z Σ V_Zᵀ` gives the parent's vectors `U = B U_Z`, which capture exactly
/// `Σ_{i<n} σ_i²` of `X`: the tails `‖X‖² − Σ_{i<n} σ_i²` are exact for this `U` and exceed the
/// optimal ones by at most `‖R‖²`. The factorisation costs `(Σ k_j)² N` instead of `p N²` or
/// `p² N`: much less wherever the children are low dimensional.
///
/// A tile's root (`root`) has no parent to merge it, so its factorisation only needs the
/// vectors for its leaf and split budgets (`tau_keep`, `tau`), not the ten times smaller
/// merge budget: for it, a tall `Z` goes through [`factor_leading`], which stops at the
/// vectors those budgets need (2.8× faster than the thin SVD on the default scene's roots;
/// its vectors are orthonormal to ~10⁻⁸, so the tails are exact to that, far inside the
/// 10⁻⁶ to which the tests hold the reported error).
fn merged(
    rect: Rect,
    rows: Vec<usize>,
    e: f64,
    children: &[&Node],
    ctx: &BlockCtx<'_>,
    root: bool,
) -> Result<Node, CompressError> {
    let z = stacked(children, ctx.n_global);
    let p = rows.len();
    let sz = if root {
        // The smallest budget asked of the root, less what `Z` does not hold (its tails add
        // that residual).
        let floor = ctx.tau_keep.min(ctx.tau) * p as f64 - (e - z.squared_norm_l2()).max(0.0);
        factor_leading(z.as_ref(), floor)?
    } else {
        factor(z.as_ref(), FactorPath::Auto)?
    };
    let resid = (e - sz.energy()).max(0.0);
    let mut tails: Vec<f64> = sz.tails.iter().map(|t| t + resid).collect();
    let mut sigma = sz.sigma.clone();
    // Columns the leaves and the parent can ask for.
    let k = smallest_n(&tails, MERGE_DELTA * ctx.tau_keep * p as f64).min(sigma.len());
    sigma.truncate(k);
    tails.truncate(k + 1);
    // U = B U_Z, in the parent's row order.
    let mut pos = vec![usize::MAX; rows.last().map_or(0, |&r| r + 1)];
    for (i, &r) in rows.iter().enumerate() {
        pos[r] = i;
    }
    let mut u = faer::Mat::<f64>::zeros(p, k);
    let mut off = 0;
    for c in children {
        let kc = c.w.nrows();
        if kc > 0 && k > 0 {
            let part = matmul(
                c.spec.u.as_ref().subcols(0, kc),
                sz.u.as_ref().subrows(off, kc).subcols(0, k),
            );
            for (i, &r) in c.rows.iter().enumerate() {
                let pi = pos[r];
                for j in 0..k {
                    u[(pi, j)] = part[(i, j)];
                }
            }
        }
        off += kc;
    }
    let w = sz.coefficients(z.as_ref(), k);
    Ok(Node {
        rect,
        rows,
        spec: Spectrum { u, sigma, tails },
        x: None,
        w,
    })
}

fn leaf_of(tile: &TileData, px: &PixelRows, nd: &Node, ctx: &BlockCtx<'_>) -> Leaf {
    let p = nd.rows.len();
    let k = nd.spec.smallest_n(ctx.tau_keep * p as f64);
    let pixels = nd.rows.iter().map(|&i| tile.pixels[i]).collect();
    if let (Some(rows), Some(v)) = (&tile.rows, ctx.v) {
        return Leaf::exact(nd.rect, pixels, &nd.rows, rows, &nd.spec, k, ctx.gram, v);
    }
    let quad = nd.rows.iter().map(|&i| tile.quad[i]).sum();
    let gathered;
    let x = match &nd.x {
        Some(x) => x,
        None => {
            gathered = px.gather(&nd.rows);
            &gathered
        }
    };
    Leaf::new(nd.rect, pixels, x.as_ref(), &nd.spec, k, ctx.gram, quad)
}

/// Adaptive quadtree over one tile (paper §4.2). A block is split when `d = c − c′ > 0`, where
/// `c′` is the cost of its children *after their own best subdivision* (computed bottom-up,
/// down to `min_block`): with leaf children this is eq. (22) exactly, and looking further
/// down keeps a split that pays only two levels deeper, so the result is never worse than any
/// fixed block size the tree contains. Blocks above [`MERGE_MIN`] pixels are factored from
/// their children's leading components ([`merged`]).
pub(crate) fn quadtree(
    tile: &TileData,
    width: u32,
    ctx: &BlockCtx<'_>,
) -> Result<(Vec<Leaf>, TreeStats), CompressError> {
    let mut stats = TreeStats::default();
    let rows = rows_in(tile, width, tile.rect);
    let px = PixelRows::of(tile);
    let Some(root) = subtree(
        tile, &px, width, tile.rect, rows, ctx, &mut stats, MERGE_MIN,
    )?
    else {
        return Ok((Vec::new(), stats));
    };
    let mut leaves: Vec<Leaf> = root
        .chosen
        .iter()
        .map(|nd| leaf_of(tile, &px, nd, ctx))
        .collect();
    leaves.sort_by_key(|l| (l.rect.y0, l.rect.x0));
    Ok((leaves, stats))
}

/// A node with the cost and the blocks of its best subdivision. The leaves are made only for
/// the blocks the root finally keeps (a leaf's exact tails cost `k N²`).
struct Sub {
    /// The node itself when it is split (else it is `chosen[0]`); a split tile root has none
    /// (nothing merges it, see [`root`]).
    own: Option<Node>,
    cost: f64,
    chosen: Vec<Node>,
}

impl Sub {
    fn node(&self) -> &Node {
        self.own.as_ref().unwrap_or(&self.chosen[0])
    }
}

#[expect(
    clippy::too_many_arguments,
    reason = "the recursion's state, passed down as is"
)]
fn subtree(
    tile: &TileData,
    px: &PixelRows,
    width: u32,
    rect: Rect,
    rows: Vec<usize>,
    ctx: &BlockCtx<'_>,
    stats: &mut TreeStats,
    merge_min: usize,
) -> Result<Option<Sub>, CompressError> {
    if rows.is_empty() {
        return Ok(None);
    }
    let kids = if px.zero(&rows) {
        Vec::new()
    } else {
        quadrants(rect, ctx.min_block)
    };
    let mut children = Vec::new();
    for r in kids {
        let child_rows: Vec<usize> = rows
            .iter()
            .copied()
            .filter(|&i| {
                let p = tile.pixels[i];
                r.contains(p % width, p / width)
            })
            .collect();
        if let Some(ch) = subtree(tile, px, width, r, child_rows, ctx, stats, merge_min)? {
            children.push(ch);
        }
    }
    let p = rows.len();
    if rect == tile.rect && p > merge_min && !children.is_empty() {
        let e = px.energy(&rows);
        return root(rect, rows, e, children, ctx, stats);
    }
    let nd = if p > merge_min && !children.is_empty() {
        let refs: Vec<&Node> = children.iter().map(Sub::node).collect();
        let e = px.energy(&rows);
        merged(rect, rows, e, &refs, ctx, rect == tile.rect)?
    } else {
        let (spec, w, x) = factor_small(px, &rows, ctx)?;
        Node {
            rect,
            rows,
            spec,
            x,
            w,
        }
    };
    let n = nd.spec.smallest_n(ctx.tau * p as f64);
    let c = cost(n, p, ctx.n_global);
    if children.is_empty() {
        return Ok(Some(Sub {
            own: None,
            cost: c,
            chosen: vec![nd],
        }));
    }
    if let Some(c_split) = split_cost(n, c, &children, ctx, stats) {
        let chosen = children.into_iter().flat_map(|ch| ch.chosen).collect();
        Ok(Some(Sub {
            own: Some(nd),
            cost: c_split,
            chosen,
        }))
    } else {
        Ok(Some(Sub {
            own: None,
            cost: c,
            chosen: vec![nd],
        }))
    }
}

/// The cost of `children`'s best subdivisions when splitting a block of `n` vectors and cost
/// `c` into them pays (`c − c′ > 0`), else `None`; counts the split and its μ (eq. 21).
fn split_cost(
    n: usize,
    c: f64,
    children: &[Sub],
    ctx: &BlockCtx<'_>,
    stats: &mut TreeStats,
) -> Option<f64> {
    let nj: Vec<usize> = children
        .iter()
        .map(|ch| {
            let node = ch.node();
            node.spec.smallest_n(ctx.tau * node.rows.len() as f64)
        })
        .collect();
    stats.splits_tried += 1;
    if let Some(m) = mu(n, &nj) {
        stats.mu_sum += m;
        stats.mu_count += 1;
    }
    let c_split: f64 = children.iter().map(|ch| ch.cost).sum();
    (c - c_split > 0.0).then(|| {
        stats.splits_taken += 1;
        c_split
    })
}

/// Stacks the merged children's coefficients `W_j` into `Z` (see [`merged`]).
fn stacked(children: &[&Node], big_n: usize) -> faer::Mat<f64> {
    let kz: usize = children.iter().map(|c| c.w.nrows()).sum();
    let mut z = faer::Mat::<f64>::zeros(kz, big_n);
    let mut off = 0;
    for c in children {
        z.as_mut()
            .subrows_mut(off, c.w.nrows())
            .copy_from(c.w.as_ref());
        off += c.w.nrows();
    }
    z
}

/// A tile's root, merged from its children. It has no parent, so its vectors serve only if
/// it stays whole: the split is decided on its spectrum's values alone ([`energies`] of `Z`,
/// with the tails [`merged`] would give: `Σ_{k ≥ n} σ_k² + (‖X‖² − ‖Z‖²)`), and it is
/// factored with vectors only when it is kept (the default scene keeps none of its roots:
/// 2.5 of the tile pass's 9.5 thread-seconds went to factoring them).
fn root(
    rect: Rect,
    rows: Vec<usize>,
    e: f64,
    children: Vec<Sub>,
    ctx: &BlockCtx<'_>,
    stats: &mut TreeStats,
) -> Result<Option<Sub>, CompressError> {
    let p = rows.len();
    let refs: Vec<&Node> = children.iter().map(Sub::node).collect();
    let z = stacked(&refs, ctx.n_global);
    let resid = (e - z.squared_norm_l2()).max(0.0);
    let tails = energy_tails(&energies(z.as_ref())?, resid);
    let n = smallest_n(&tails, ctx.tau * p as f64);
    let c = cost(n, p, ctx.n_global);
    if let Some(c_split) = split_cost(n, c, &children, ctx, stats) {
        let chosen = children.into_iter().flat_map(|ch| ch.chosen).collect();
        return Ok(Some(Sub {
            own: None,
            cost: c_split,
            chosen,
        }));
    }
    let nd = merged(rect, rows, e, &refs, ctx, true)?;
    Ok(Some(Sub {
        own: None,
        cost: c,
        chosen: vec![nd],
    }))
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
    let px = PixelRows::of(tile);
    for y0 in (r.y0..r.y0 + r.h).step_by(b) {
        for x0 in (r.x0..r.x0 + r.w).step_by(b) {
            let rect = Rect {
                x0,
                y0,
                w: (b as u32).min(r.x0 + r.w - x0),
                h: (b as u32).min(r.y0 + r.h - y0),
            };
            if let Some(nd) = node(tile, &px, width, rect, ctx)? {
                leaves.push(leaf_of(tile, &px, &nd, ctx));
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
    let spec = factor_to(x, ctx.path, ctx.tau_keep * pixels.len() as f64)?;
    let k = spec.smallest_n(ctx.tau_keep * pixels.len() as f64);
    let quad = ctx.gram.quad_sum(x);
    Ok(Leaf::new(rect, pixels, x, &spec, k, ctx.gram, quad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A 64 × 64 tile whose rows mix a few smooth patterns, with a sharp edge and noise, so
    /// that blocks have varied dimensionality.
    fn tile(n: usize) -> TileData {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let basis: Vec<Vec<f64>> = (0..12)
            .map(|_| (0..n).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        let pixels: Vec<u32> = (0..64 * 64).collect();
        let x = faer::Mat::from_fn(64 * 64, n, |i, j| {
            let (px, py) = ((i % 64) as f64 / 64.0, (i / 64) as f64 / 64.0);
            let mut v = 0.0;
            for (k, b) in basis.iter().enumerate() {
                let w = ((k as f64 + 1.0) * (px * 3.1 + py * 1.7)).sin() / (k as f64 + 1.0);
                let edge = if px + 0.3 * py > 0.6 && k % 3 == 0 {
                    2.0
                } else {
                    1.0
                };
                v += w * edge * b[j];
            }
            v + 1e-3 * (((i * 31 + j * 17) % 101) as f64 / 101.0 - 0.5)
        });
        let norm2 = x.squared_norm_l2();
        // G = I: each row's x G xᵀ is its squared norm.
        let quad = (0..x.nrows())
            .map(|i| (0..n).map(|j| x[(i, j)] * x[(i, j)]).sum())
            .collect();
        TileData {
            rect: Rect {
                x0: 0,
                y0: 0,
                w: 64,
                h: 64,
            },
            pixels,
            x: TileX::Columns(x),
            norm2,
            loss2: 0.0,
            quad,
            rows: None,
        }
    }

    /// A block's rows read from either layout of a tile's `X` are the rows themselves, in the
    /// order asked, with their energy and whether they are all zero.
    #[test]
    fn pixel_rows_gather_a_blocks_rows_from_either_layout() {
        let (p, n) = (37, 11);
        let mut x = faer::Mat::from_fn(p, n, |i, j| ((i * 31 + j * 17) % 23) as f64 - 11.0);
        for j in 0..n {
            x[(5, j)] = 0.0;
            x[(6, j)] = 0.0;
        }
        let mut data = vec![0.0; p * n];
        for i in 0..p {
            for j in 0..n {
                data[i * n + j] = x[(i, j)];
            }
        }
        let mut td = tile(4);
        td.pixels = (0..p as u32).collect();
        let max = (0..p)
            .map(|i| (0..n).fold(0.0f64, |m, j| m.max(x[(i, j)].abs())))
            .collect();
        let norm2 = (0..p)
            .map(|i| (0..n).map(|j| x[(i, j)] * x[(i, j)]).sum())
            .collect();
        let rows = TileX::Rows {
            data,
            n,
            max,
            norm2,
        };
        for layout in [TileX::Columns(x.clone()), rows] {
            td.x = layout;
            let px = PixelRows::of(&td);
            for rows in [
                vec![3usize],
                vec![0, 1, 2, 3],
                (0..p).rev().step_by(2).collect(),
            ] {
                let want = crate::linalg::gather_rows(x.as_ref(), &rows);
                assert_eq!(px.gather(&rows), want);
                let e = px.energy(&rows);
                assert!((e - want.squared_norm_l2()).abs() <= 1e-12 * e);
                assert!(!px.zero(&rows));
            }
            assert!(px.zero(&[5, 6]));
            assert_eq!(px.energy(&[5, 6]), 0.0);
        }
    }

    /// Factoring parents from their children's components makes the decisions of factoring
    /// every block from its rows: the same leaves with the same n, and tails within the
    /// merge's bound.
    #[test]
    fn merged_parents_decide_as_direct_ones() -> Result<(), CompressError> {
        let n = 40;
        let td = tile(n);
        let gram = crate::basis::BasisGram::new(faer::Mat::<f64>::identity(n, n));
        let tau = 1e-3 * td.norm2 / (64.0 * 64.0);
        let ctx = BlockCtx {
            n_global: n,
            gram: &gram,
            v: None,
            tau,
            tau_keep: tau * 0.25,
            min_block: 2,
            path: FactorPath::Auto,
        };
        let run = |merge_min| -> Result<Vec<(Rect, usize, f64)>, CompressError> {
            let mut stats = TreeStats::default();
            let rows: Vec<usize> = (0..td.pixels.len()).collect();
            let px = PixelRows::of(&td);
            let sub = subtree(&td, &px, 64, td.rect, rows, &ctx, &mut stats, merge_min)?
                .ok_or(CompressError::NoActivePixels)?;
            let mut out: Vec<(Rect, usize, f64)> = sub
                .chosen
                .iter()
                .map(|nd| leaf_of(&td, &px, nd, &ctx))
                .map(|l| {
                    let p = l.pixels.len() as f64;
                    let k = smallest_n(&l.tails, tau * p);
                    (l.rect, k, l.tails[k])
                })
                .collect();
            out.sort_by_key(|a| (a.0.y0, a.0.x0));
            Ok(out)
        };
        let direct = run(usize::MAX)?;
        let merged = run(MERGE_MIN)?;
        assert!(direct.len() > 4, "the tile was not split: {}", direct.len());
        assert_eq!(direct.len(), merged.len());
        for (d, m) in direct.iter().zip(&merged) {
            assert_eq!(d.0, m.0);
            assert_eq!(d.1, m.1, "n at {:?}", d.0);
            let p = (d.0.w * d.0.h) as f64;
            assert!(m.2 <= d.2 + 6.0 * MERGE_DELTA * ctx.tau_keep * p + 1e-12 * td.norm2);
        }
        Ok(())
    }
}
