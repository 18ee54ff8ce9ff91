//! The adaptive quadtree over one tile (paper §4.2): a block is split where the d-metric says
//! its children cost less ([`crate::metric`]), judged bottom-up on each child's own best
//! subdivision.
//!
//! Blocks above [`MERGE_MIN`] pixels are factored from their children's leading components
//! ([`merged`]) rather than from their rows.

use faer::{Mat, MatRef};

use crate::CompressError;
use crate::factor::{FactorPath, Spectrum, factor, factor_leading};
use crate::leaf::{BlockCtx, Leaf};
use crate::metric::{SplitStats, cost};
use crate::tile::{PixelRows, ProjectedTile, Rect, rows_in};

/// Blocks with more pixels than this are factored from their children's leading components
/// ([`merged`]) instead of from their rows.
pub(crate) const MERGE_MIN: usize = 64;

/// A child passes its parent the components it needs for a per-pixel budget this many times
/// smaller than the one leaves keep: what it leaves out (at most this fraction of the keep
/// budget, per level) only loosens the parent's tails, never the exact accounting. It trades
/// the merges' eigen problems, which grow with the cube of the rows the children stack,
/// against a few more multiply-adds per pixel (`stages` bench, `blocks`).
pub(crate) const MERGE_DELTA: f64 = 0.125;

/// A factored block of the tree.
struct Node {
    rect: Rect,
    /// Its rows of the tile.
    rows: Vec<usize>,
    spec: Spectrum,
    /// The block's rows of `X`, for the nodes factored from them (a merged node's are only
    /// gathered if it becomes a leaf that needs them).
    x: Option<Mat<f64>>,
    /// `U_kᵀ X` for the first `k` vectors the parent merges (`k × N`).
    w: Mat<f64>,
}

/// A node with the cost and the blocks of its best subdivision. The leaves are made only for
/// the blocks the root finally keeps (a leaf's exact tails cost `k N²`).
struct Subdivision {
    /// The node itself when it is split (else it is `chosen[0]`); a split tile root has none
    /// (nothing merges it).
    own: Option<Node>,
    cost: f64,
    chosen: Vec<Node>,
}

impl Subdivision {
    fn node(&self) -> &Node {
        self.own.as_ref().unwrap_or(&self.chosen[0])
    }

    /// Itself kept whole, at cost `cost`.
    fn whole(nd: Node, cost: f64) -> Subdivision {
        Subdivision {
            own: None,
            cost,
            chosen: vec![nd],
        }
    }

    /// Split into `children`'s subdivisions, at their cost `cost`, keeping `own` for a parent
    /// to merge.
    fn split(own: Option<Node>, cost: f64, children: Vec<Subdivision>) -> Subdivision {
        let chosen = children.into_iter().flat_map(|ch| ch.chosen).collect();
        Subdivision { own, cost, chosen }
    }
}

/// Adaptive quadtree over one tile (paper §4.2). A block is split when `d = c − c′ > 0`, where
/// `c′` is the cost of its children *after their own best subdivision* (computed bottom-up,
/// down to `min_block`): with leaf children this is eq. (22) exactly, and looking further
/// down keeps a split that pays only two levels deeper, so the result is never worse than any
/// fixed block size the tree contains.
pub(crate) fn quadtree(
    tile: &ProjectedTile,
    width: u32,
    ctx: &BlockCtx<'_>,
) -> Result<(Vec<Leaf>, SplitStats), CompressError> {
    quadtree_merging(tile, width, ctx, MERGE_MIN)
}

/// [`quadtree`] with blocks above `merge_min` pixels merged from their children.
fn quadtree_merging(
    tile: &ProjectedTile,
    width: u32,
    ctx: &BlockCtx<'_>,
    merge_min: usize,
) -> Result<(Vec<Leaf>, SplitStats), CompressError> {
    let mut stats = SplitStats::default();
    let px = PixelRows::of(tile);
    let tree = Tree {
        tile,
        px: &px,
        width,
        ctx,
        merge_min,
    };
    let rows = rows_in(tile, width, tile.rect);
    let Some(root) = tree.subtree(tile.rect, rows, &mut stats)? else {
        return Ok((Vec::new(), stats));
    };
    let mut leaves: Vec<Leaf> = root
        .chosen
        .iter()
        .map(|nd| Leaf::of_block(tile, &px, nd.rect, &nd.rows, &nd.spec, nd.x.as_ref(), ctx))
        .collect();
    leaves.sort_by_key(|l| (l.rect.y0, l.rect.x0));
    Ok((leaves, stats))
}

/// What the recursion over one tile shares.
struct Tree<'a> {
    tile: &'a ProjectedTile,
    px: &'a PixelRows<'a>,
    width: u32,
    ctx: &'a BlockCtx<'a>,
    merge_min: usize,
}

impl Tree<'_> {
    /// The best subdivision of the block `rect` (its rows `rows` of the tile); `None` for a
    /// block without pixels.
    fn subtree(
        &self,
        rect: Rect,
        rows: Vec<usize>,
        stats: &mut SplitStats,
    ) -> Result<Option<Subdivision>, CompressError> {
        if rows.is_empty() {
            return Ok(None);
        }
        let (tile, ctx) = (self.tile, self.ctx);
        let kids = if self.px.zero(&rows) {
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
                    r.contains(p % self.width, p / self.width)
                })
                .collect();
            if let Some(ch) = self.subtree(r, child_rows, stats)? {
                children.push(ch);
            }
        }
        let p = rows.len();
        // A tile's root has no parent to merge it, so a split root keeps no node.
        let root = rect == tile.rect;
        let nd = if p > self.merge_min && !children.is_empty() {
            let refs: Vec<&Node> = children.iter().map(Subdivision::node).collect();
            let e = self.px.energy(&rows);
            merged(rect, rows, e, &refs, ctx, root)?
        } else {
            let (spec, w, x) = factor_small(self.px, &rows, ctx)?;
            Node {
                rect,
                rows,
                spec,
                x: Some(x),
                w,
            }
        };
        let n = ctx.split.vectors(&nd.spec.tails, p);
        let c = cost(n, p, ctx.n_global);
        if children.is_empty() {
            return Ok(Some(Subdivision::whole(nd, c)));
        }
        Ok(Some(match split_cost(n, c, &children, ctx, stats) {
            Some(c_split) => Subdivision::split((!root).then_some(nd), c_split, children),
            None => Subdivision::whole(nd, c),
        }))
    }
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

/// How many vectors of a block of `p` pixels its parent merges: those for a per-pixel budget
/// [`MERGE_DELTA`] times the one its leaves keep.
fn merge_count(spec: &Spectrum, p: usize, ctx: &BlockCtx<'_>) -> usize {
    ctx.keep.scaled(MERGE_DELTA).vectors(&spec.tails, p)
}

/// A block below [`MERGE_MIN`] factored from its own rows, with the coefficients its parent
/// merges and the gathered rows.
fn factor_small(
    px: &PixelRows<'_>,
    rows: &[usize],
    ctx: &BlockCtx<'_>,
) -> Result<(Spectrum, Mat<f64>, Mat<f64>), CompressError> {
    let x = px.gather(rows);
    let spec = factor(x.as_ref(), FactorPath::Auto)?;
    let w = spec.coefficients(x.as_ref(), merge_count(&spec, rows.len(), ctx));
    Ok((spec, w, x))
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
/// vectors for its leaf and split budgets, not the smaller merge budget: for it, a tall `Z`
/// goes through [`factor_leading`], which stops at the vectors those budgets need (its vectors
/// are orthonormal to ~10⁻⁸, so the tails are exact to that).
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
        let floor = ctx.keep.tighter(ctx.split).allowance(p) - (e - z.squared_norm_l2()).max(0.0);
        factor_leading(z.as_ref(), floor)?
    } else {
        factor(z.as_ref(), FactorPath::Auto)?
    };
    let resid = (e - sz.energy()).max(0.0);
    let mut tails: Vec<f64> = sz.tails.iter().map(|t| t + resid).collect();
    let mut sigma = sz.sigma.clone();
    // Columns the leaves and the parent can ask for.
    let k = ctx
        .keep
        .scaled(MERGE_DELTA)
        .vectors(&tails, p)
        .min(sigma.len());
    sigma.truncate(k);
    tails.truncate(k + 1);
    let u = lifted(&rows, children, sz.u.as_ref(), k);
    let w = sz.coefficients(z.as_ref(), k);
    Ok(Node {
        rect,
        rows,
        spec: Spectrum { u, sigma, tails },
        x: None,
        w,
    })
}

/// `U = B U_Z` (first `k` columns) in the parent's row order `rows`, for `B = blockdiag(U_j)`
/// of the merged `children`.
fn lifted(rows: &[usize], children: &[&Node], uz: MatRef<'_, f64>, k: usize) -> Mat<f64> {
    let mut pos = vec![usize::MAX; rows.last().map_or(0, |&r| r + 1)];
    for (i, &r) in rows.iter().enumerate() {
        pos[r] = i;
    }
    let mut u = Mat::<f64>::zeros(rows.len(), k);
    let mut off = 0;
    for c in children {
        let kc = c.w.nrows();
        if kc > 0 && k > 0 {
            let part = crate::dense::matmul(
                c.spec.u.as_ref().subcols(0, kc),
                uz.subrows(off, kc).subcols(0, k),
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
    u
}

/// The cost of `children`'s best subdivisions when splitting a block of `n` vectors and cost
/// `c` into them pays (`c − c′ > 0`), else `None`; counts the split and its μ (eq. 21).
fn split_cost(
    n: usize,
    c: f64,
    children: &[Subdivision],
    ctx: &BlockCtx<'_>,
    stats: &mut SplitStats,
) -> Option<f64> {
    let nj: Vec<usize> = children
        .iter()
        .map(|ch| {
            let node = ch.node();
            ctx.split.vectors(&node.spec.tails, node.rows.len())
        })
        .collect();
    stats.tried(n, &nj);
    let c_split: f64 = children.iter().map(|ch| ch.cost).sum();
    (c - c_split > 0.0).then(|| {
        stats.splits_taken += 1;
        c_split
    })
}

/// Stacks the merged children's coefficients `W_j` into `Z` (see [`merged`]).
fn stacked(children: &[&Node], big_n: usize) -> Mat<f64> {
    let kz: usize = children.iter().map(|c| c.w.nrows()).sum();
    let mut z = Mat::<f64>::zeros(kz, big_n);
    let mut off = 0;
    for c in children {
        z.as_mut()
            .subrows_mut(off, c.w.nrows())
            .copy_from(c.w.as_ref());
        off += c.w.nrows();
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::budget::Budget;
    use crate::global_loss::BasisGram;
    use crate::tile::testing::test_tile;

    /// Factoring parents from their children's components makes the decisions of factoring
    /// every block from its rows: the same leaves with the same n, and tails within the
    /// merge's bound.
    #[test]
    fn merged_parents_decide_as_direct_ones() -> Result<(), CompressError> {
        let n = 40;
        let td = test_tile(n);
        let gram = BasisGram::new(Mat::<f64>::identity(n, n));
        let tau = 1e-3 * td.norm2 / (64.0 * 64.0);
        let split = Budget::per_pixel(tau);
        let ctx = BlockCtx {
            n_global: n,
            gram: &gram,
            v: None,
            split,
            keep: split.scaled(0.25),
            min_block: 2,
        };
        let run = |merge_min| -> Result<Vec<(Rect, usize, f64)>, CompressError> {
            let (leaves, _) = quadtree_merging(&td, 64, &ctx, merge_min)?;
            Ok(leaves
                .iter()
                .map(|l| {
                    let k = split.vectors(&l.tails, l.p());
                    (l.rect, k, l.tails[k])
                })
                .collect())
        };
        let direct = run(usize::MAX)?;
        let merged = run(MERGE_MIN)?;
        assert!(direct.len() > 4, "the tile was not split: {}", direct.len());
        assert_eq!(direct.len(), merged.len());
        for (d, m) in direct.iter().zip(&merged) {
            assert_eq!(d.0, m.0);
            assert_eq!(d.1, m.1, "n at {:?}", d.0);
            let p = (d.0.w * d.0.h) as f64;
            assert!(m.2 <= d.2 + 6.0 * MERGE_DELTA * ctx.keep.tau() * p + 1e-12 * td.norm2);
        }
        Ok(())
    }
}
