//! One tile's quadtree of candidate blocks: for every node, its local basis (the eigenvectors
//! of the block's Gram matrix) and the exact image error of every rank under every probe.
//!
//! With `U` orthonormal, the block's relit image at rank `n` is `U_n U_nᵀ b` for the exact
//! image `b = X L`, whatever the accuracy of `U` itself, so the error tables below are the
//! error the renderer shows (up to the f32 storage of `U` and `W`).

use faer::{Accum, Mat, MatRef, Par, Side};

use crate::CompressError;

/// A candidate block: the active pixels of a rectangle of the tile.
pub(super) struct Node {
    /// Left column, top row, width and height in image pixels.
    pub rect: [u32; 4],
    /// Rows of the tile (indices into [`Tile::pixels`]) inside `rect`, row-major.
    pub rows: Vec<usize>,
    /// Child nodes (indices into [`Tile::nodes`]) that cover the same rows; empty for a leaf.
    pub children: Vec<usize>,
    /// `p × p` eigenvectors of the block's Gram matrix, by descending eigenvalue.
    pub u: Mat<f64>,
    /// `(p + 1) × K`: `err[n·K + k]` is `Σ_x ((b − U_n U_nᵀ b)_{x,k} / s_{x,k})²`, the summed
    /// squared relative error of probe `k` at rank `n`.
    pub err: Vec<f64>,
}

impl Node {
    /// Pixels `p` of the block.
    pub(super) fn p(&self) -> usize {
        self.rows.len()
    }
}

/// The rows of one tile, restricted to the lights some row of the tile sees, and its nodes;
/// node 0 is the root.
pub(super) struct Tile {
    /// Active pixels (`y · width + x`), the order of the rows of `x`.
    pub pixels: Vec<u32>,
    /// Lights (cube texels) with a non-zero entry in some row: the columns of `x`.
    pub support: Vec<u32>,
    /// `m × s` rows on the support.
    pub x: Mat<f64>,
    /// Candidate blocks.
    pub nodes: Vec<Node>,
}

/// What a tile needs besides its rows.
pub(super) struct TileInput<'a> {
    /// Image width, to place pixels.
    pub width: usize,
    /// Lights `l` per row.
    pub lights: usize,
    /// `l × K` probe radiance, column `k` = probe `k`.
    pub probes: MatRef<'a, f64>,
    /// Per probe, the floor of the pixel scale (`φ` times the image's mean).
    pub floors: &'a [f64],
    /// Smallest block side.
    pub min_block: u32,
}

impl Tile {
    /// Builds the tile covering `rect` from the rows of its active `pixels` (`m × l`, f32).
    pub(super) fn build(
        rect: [u32; 4],
        pixels: Vec<u32>,
        rows: &[f32],
        input: &TileInput<'_>,
    ) -> Result<Tile, CompressError> {
        let (m, l) = (pixels.len(), input.lights);
        let support: Vec<u32> = (0..l)
            .filter(|&j| (0..m).any(|i| rows[i * l + j] != 0.0))
            .map(|j| j as u32)
            .collect();
        let x = Mat::<f64>::from_fn(m, support.len(), |i, c| {
            rows[i * l + support[c] as usize] as f64
        });
        let k = input.probes.ncols();
        let lp = Mat::<f64>::from_fn(support.len(), k, |c, q| {
            input.probes[(support[c] as usize, q)]
        });
        let b = product(x.as_ref(), lp.as_ref());
        let inv_scale = Mat::<f64>::from_fn(m, k, |i, q| 1.0 / b[(i, q)].max(input.floors[q]));
        let gram = product(x.as_ref(), x.transpose());
        let mut tile = Tile {
            pixels,
            support,
            x,
            nodes: Vec::new(),
        };
        let all: Vec<usize> = (0..m).collect();
        tile.add_node(rect, all, input, &gram, &b, &inv_scale)?;
        Ok(tile)
    }

    /// Adds the node of `rect` (rows `rows`) and, recursively, its children; returns its index.
    fn add_node(
        &mut self,
        rect: [u32; 4],
        rows: Vec<usize>,
        input: &TileInput<'_>,
        gram: &Mat<f64>,
        b: &Mat<f64>,
        inv_scale: &Mat<f64>,
    ) -> Result<usize, CompressError> {
        let (u, err) = node_tables(&rows, gram, b, inv_scale)?;
        let quarters = self.quarters(rect, &rows, input);
        let index = self.nodes.len();
        self.nodes.push(Node {
            rect,
            rows,
            children: Vec::new(),
            u,
            err,
        });
        let mut children = Vec::with_capacity(quarters.len());
        for (r, inside) in quarters {
            children.push(self.add_node(r, inside, input, gram, b, inv_scale)?);
        }
        self.nodes[index].children = children;
        Ok(index)
    }
}

impl Tile {
    /// The non-empty quarters of `rect` with their rows, or none when `rect` is at the
    /// smallest block side.
    fn quarters(
        &self,
        rect: [u32; 4],
        rows: &[usize],
        input: &TileInput<'_>,
    ) -> Vec<([u32; 4], Vec<usize>)> {
        let [x0, y0, w, h] = rect;
        if w <= input.min_block && h <= input.min_block {
            return Vec::new();
        }
        let (wl, hl) = (w.div_ceil(2).max(1), h.div_ceil(2).max(1));
        let mut out = Vec::new();
        for (cx, cw) in [(x0, wl), (x0 + wl, w - wl)] {
            for (cy, ch) in [(y0, hl), (y0 + hl, h - hl)] {
                if cw == 0 || ch == 0 {
                    continue;
                }
                let inside: Vec<usize> = rows
                    .iter()
                    .copied()
                    .filter(|&r| {
                        let p = self.pixels[r] as usize;
                        let (px, py) = ((p % input.width) as u32, (p / input.width) as u32);
                        px >= cx && px < cx + cw && py >= cy && py < cy + ch
                    })
                    .collect();
                if !inside.is_empty() {
                    out.push(([cx, cy, cw, ch], inside));
                }
            }
        }
        out
    }
}

/// The eigenvectors of the block's Gram matrix (descending) and its error table.
fn node_tables(
    rows: &[usize],
    gram: &Mat<f64>,
    b: &Mat<f64>,
    inv_scale: &Mat<f64>,
) -> Result<(Mat<f64>, Vec<f64>), CompressError> {
    let p = rows.len();
    let k = b.ncols();
    let g = Mat::<f64>::from_fn(p, p, |i, j| gram[(rows[i], rows[j])]);
    let evd = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| CompressError::Factorization {
            what: "block Gram eigen decomposition",
        })?;
    // faer orders eigenvalues ascending: reverse the columns.
    let vecs = evd.U();
    let u = Mat::<f64>::from_fn(p, p, |i, j| vecs[(i, p - 1 - j)]);
    let br = Mat::<f64>::from_fn(p, k, |i, q| b[(rows[i], q)]);
    let coeffs = product(u.transpose(), br.as_ref());
    let mut residual = br;
    let mut err = Vec::with_capacity((p + 1) * k);
    let weighted = |res: &Mat<f64>, out: &mut Vec<f64>| {
        for q in 0..k {
            let mut s = 0.0;
            for i in 0..p {
                let r = res[(i, q)] * inv_scale[(rows[i], q)];
                s += r * r;
            }
            out.push(s);
        }
    };
    weighted(&residual, &mut err);
    for j in 0..p {
        for q in 0..k {
            let c = coeffs[(j, q)];
            for i in 0..p {
                residual[(i, q)] -= u[(i, j)] * c;
            }
        }
        weighted(&residual, &mut err);
    }
    Ok((u, err))
}

/// `a · b` in f64 on the calling thread (tiles run in parallel).
pub(super) fn product(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::<f64>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(c.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    c
}
