//! Tiles: the square pieces of the image that rows are fetched, projected and factored in,
//! and a tile's projected rows `X = T V_g`.

use std::borrow::Cow;

use faer::{Mat, MatRef};

use crate::TransportSource;
use crate::dense::{col_slice, col_slice_mut};

/// An axis-aligned pixel rectangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub(crate) struct Rect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

impl Rect {
    pub(crate) fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x0 + self.w && y >= self.y0 && y < self.y0 + self.h
    }
}

/// The tiles (row-major grid of `tile × tile` rectangles) covering the image.
pub(crate) fn tiles(width: usize, height: usize, tile: usize) -> Vec<Rect> {
    let mut out = Vec::new();
    for y0 in (0..height).step_by(tile) {
        for x0 in (0..width).step_by(tile) {
            out.push(Rect {
                x0: x0 as u32,
                y0: y0 as u32,
                w: tile.min(width - x0) as u32,
                h: tile.min(height - y0) as u32,
            });
        }
    }
    out
}

/// Active pixels of `rect` in raster order.
pub(crate) fn active_in(source: &dyn TransportSource, rect: Rect) -> Vec<u32> {
    let width = source.width() as u32;
    let mut out = Vec::new();
    for y in rect.y0..rect.y0 + rect.h {
        for x in rect.x0..rect.x0 + rect.w {
            let p = y * width + x;
            if source.active(p as usize) {
                out.push(p);
            }
        }
    }
    out
}

/// One tile's active pixels and their projected rows.
pub(crate) struct ProjectedTile {
    /// The tile.
    pub rect: Rect,
    /// Active pixels in raster order within the tile.
    pub pixels: Vec<u32>,
    /// `X = T V_g`, one row per pixel.
    pub x: ProjectedRows,
    /// `‖T_tile‖²_F`.
    pub norm2: f64,
    /// `‖T_tile − X V_gᵀ‖²_F`, exact for the stored (rounded) basis.
    pub loss2: f64,
    /// `x G xᵀ` of every row ([`crate::global_loss::BasisGram::quad_rows`]): what its block
    /// can recover at most is `2‖x‖² − x G xᵀ`. Empty on the f32 route ([`ProjectedTile::rows`]).
    pub quad: Vec<f64>,
    /// The fetched rows, kept where `x` came from f32 products
    /// ([`crate::project::project_tile`]): a leaf's errors are then computed from them
    /// ([`crate::leaf::Leaf::exact`]).
    pub rows: Option<SupportRows>,
}

/// A tile's `X = T V_g` (`p × N`), in the layout its route writes and its readers want.
pub(crate) enum ProjectedRows {
    /// Column-major: the f64 route, which the clustered methods concatenate.
    ColumnMajor(Mat<f64>),
    /// Row-major (`p · N` entries, each pixel's row contiguous): the f32 route, whose reader
    /// is the blocks' gather of their rows ([`PixelRows`]), with each row's largest
    /// magnitude and squared norm (summed in column order), which the projection has at hand.
    RowMajor {
        data: Vec<f64>,
        n: usize,
        max: Vec<f64>,
        norm2: Vec<f64>,
    },
}

impl ProjectedRows {
    /// `X` as a matrix view, in either layout.
    pub(crate) fn view(&self) -> MatRef<'_, f64> {
        match self {
            ProjectedRows::ColumnMajor(m) => m.as_ref(),
            ProjectedRows::RowMajor { data, n, .. } => {
                MatRef::from_row_major_slice(data, data.len().checked_div(*n).unwrap_or(0), *n)
            }
        }
    }
}

/// A tile's fetched rows on the basis support, kept for the exact errors of its leaves where
/// its projection ran in f32.
pub(crate) struct SupportRows {
    /// `p × s` row-major: each row's entries on the basis support (`s` = its length); the
    /// other lights meet zero rows of `V_g`.
    pub t: Vec<f32>,
    pub s: usize,
    /// `‖t‖²` of each whole row (every light).
    pub norm2: Vec<f64>,
    /// Each row's estimated global loss `‖t‖² − ‖x̃‖²` (`G = I`, the f32 `x̃`): only the split
    /// of the reported error into its global and block parts reads it, never its total.
    pub est: Vec<f64>,
}

/// A tile's `X` pixel by pixel for its blocks: each pixel's row contiguous, with its largest
/// magnitude and its squared norm.
///
/// A block's rows gathered from a column-major `X` (`p × N`) would read `N` columns far apart
/// for every small block; from rows stored contiguously they are `p` streams. The f32 route's
/// projection writes `X` row-major ([`ProjectedRows::RowMajor`]), which is read in place; the
/// f64 route's column-major `X` is copied once, by 64 × 64 tiles.
pub(crate) struct PixelRows<'a> {
    /// `p · N`, row-major.
    data: Cow<'a, [f64]>,
    n: usize,
    max: Cow<'a, [f64]>,
    norm2: Cow<'a, [f64]>,
}

impl<'a> PixelRows<'a> {
    pub(crate) fn of(tile: &'a ProjectedTile) -> PixelRows<'a> {
        let (p, n) = (tile.x.view().nrows(), tile.x.view().ncols());
        match &tile.x {
            ProjectedRows::RowMajor {
                data, max, norm2, ..
            } => PixelRows {
                data: Cow::Borrowed(data),
                n,
                max: Cow::Borrowed(max),
                norm2: Cow::Borrowed(norm2),
            },
            ProjectedRows::ColumnMajor(m) => {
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
    pub(crate) fn gather(&self, rows: &[usize]) -> faer::Mat<f64> {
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
    pub(crate) fn zero(&self, rows: &[usize]) -> bool {
        rows.iter().all(|&i| self.max[i] == 0.0)
    }

    /// `‖X_rows‖²`, summed in row order.
    pub(crate) fn energy(&self, rows: &[usize]) -> f64 {
        rows.iter().map(|&i| self.norm2[i]).sum()
    }
}

/// The indices of the tile's pixels inside `rect`.
pub(crate) fn rows_in(tile: &ProjectedTile, width: u32, rect: Rect) -> Vec<usize> {
    tile.pixels
        .iter()
        .enumerate()
        .filter(|&(_, &p)| rect.contains(p % width, p / width))
        .map(|(i, _)| i)
        .collect()
}

/// A test tile.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A 64 × 64 tile whose rows mix a few smooth patterns, with a sharp edge and noise, so
    /// that blocks have varied dimensionality.
    pub(crate) fn test_tile(n: usize) -> ProjectedTile {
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
        ProjectedTile {
            rect: Rect {
                x0: 0,
                y0: 0,
                w: 64,
                h: 64,
            },
            pixels,
            x: ProjectedRows::ColumnMajor(x),
            norm2,
            loss2: 0.0,
            quad,
            rows: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::test_tile;
    use super::*;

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
        let mut td = test_tile(4);
        td.pixels = (0..p as u32).collect();
        let max = (0..p)
            .map(|i| (0..n).fold(0.0f64, |m, j| m.max(x[(i, j)].abs())))
            .collect();
        let norm2 = (0..p)
            .map(|i| (0..n).map(|j| x[(i, j)] * x[(i, j)]).sum())
            .collect();
        let rows = ProjectedRows::RowMajor {
            data,
            n,
            max,
            norm2,
        };
        for layout in [ProjectedRows::ColumnMajor(x.clone()), rows] {
            td.x = layout;
            let px = PixelRows::of(&td);
            for rows in [
                vec![3usize],
                vec![0, 1, 2, 3],
                (0..p).rev().step_by(2).collect(),
            ] {
                let want = crate::dense::gather_rows(x.as_ref(), &rows);
                assert_eq!(px.gather(&rows), want);
                let e = px.energy(&rows);
                assert!((e - want.squared_norm_l2()).abs() <= 1e-12 * e);
                assert!(!px.zero(&rows));
            }
            assert!(px.zero(&[5, 6]));
            assert_eq!(px.energy(&[5, 6]), 0.0);
        }
    }
}
