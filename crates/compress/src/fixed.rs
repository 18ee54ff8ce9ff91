//! The fixed-structure baselines: square blocks of `B × B` pixels (Nayar et al. 2004) and
//! global PCA, one block over every active pixel.

use faer::MatRef;

use crate::CompressError;
use crate::factor::{FactorPath, factor, factor_leading};
use crate::leaf::{BlockCtx, Leaf};
use crate::tile::{PixelRows, ProjectedTile, Rect, rows_in};

/// Fixed `b × b` blocks aligned to the image origin, within one tile (whose side is a
/// multiple of `b`).
pub(crate) fn fixed_blocks(
    tile: &ProjectedTile,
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
            let rows = rows_in(tile, width, rect);
            if rows.is_empty() {
                continue;
            }
            let x = px.gather(&rows);
            let spec = factor(x.as_ref(), FactorPath::Auto)?;
            leaves.push(Leaf::of_block(tile, &px, rect, &rows, &spec, Some(&x), ctx));
        }
    }
    Ok(leaves)
}

/// One leaf over all rows of `x` (global PCA), keeping the vectors of `ctx.keep`.
pub(crate) fn single_leaf(
    rect: Rect,
    pixels: Vec<u32>,
    x: MatRef<'_, f64>,
    ctx: &BlockCtx<'_>,
) -> Result<Leaf, CompressError> {
    let p = pixels.len();
    let spec = factor_leading(x, ctx.keep.allowance(p))?;
    let k = ctx.keep.vectors(&spec.tails, p);
    let quad = ctx.gram.quad_sum(x);
    Ok(Leaf::new(rect, pixels, x, &spec, k, ctx.gram, quad))
}
