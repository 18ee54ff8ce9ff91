//! Leaves: the blocks (or clusters) every method ends with, each with its vectors, its
//! coefficients and the exact tails of its truncation, and their assembly into the model.
//!
//! A streamed leaf keeps the vectors of a budget [`crate::budget::KEEP`] times smaller than the
//! estimated one, with the exact tail energies `tails[j] = Σ_{k ≥ j} σ_k²` of the stored
//! factors, so that the exact budget, known only after the pass, can truncate it
//! ([`crate::budget::final_threshold`]) and the reported error is the exact sum of what is
//! discarded.

use faer::{Mat, MatRef};

use crate::budget::Budget;
use crate::dense::{matmul, par_for, to_f32_rows};
use crate::factor::Spectrum;
use crate::global_loss::BasisGram;
use crate::model::Block;
use crate::tile::{PixelRows, ProjectedTile, Rect, SupportRows};

/// What every block of a pass shares: the global basis, the error budgets and the smallest
/// block side.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BlockCtx<'a> {
    /// `N`.
    pub n_global: usize,
    /// `V_gᵀ V_g` of the stored basis, for the exact loss accounting of [`Leaf`].
    pub gram: &'a BasisGram,
    /// The stored basis on its support (`V_g[support, :]`), for the exact errors of leaves
    /// whose tile kept its rows ([`ProjectedTile::rows`]).
    pub v: Option<MatRef<'a, f64>>,
    /// The budget the split decisions use.
    pub split: Budget,
    /// The budget whose vectors a leaf keeps (at most `split`).
    pub keep: Budget,
    /// Smallest block side the quadtree may split down to.
    pub min_block: usize,
}

/// One block or cluster with its first `k` vectors.
#[derive(Clone, Debug)]
pub(crate) struct Leaf {
    pub rect: Rect,
    pub pixels: Vec<u32>,
    /// `p × k`, row-major.
    pub u: Vec<f32>,
    /// `k × N`, row-major.
    pub w: Vec<f32>,
    /// First `k` singular values.
    pub sigma: Vec<f64>,
    /// `tails[j]` for `j ≤ k`.
    pub tails: Vec<f64>,
}

impl Leaf {
    /// Keeps the first `k` vectors of `spec` for the rows `x` of `pixels`.
    ///
    /// The tails are exact for the stored basis even though its f32 columns are orthonormal
    /// only to ~1e-8: with `G = V_gᵀV_g`, keeping `W_n = U_nᵀX` loses
    /// `E − Σ_{k<n} (2‖w_k‖² − w_k G w_kᵀ)` of `‖T‖²` beyond the global loss, where
    /// `E = 2‖X‖² − Σ x G xᵀ` is what the block can recover at most (`quad` is that
    /// `Σ x G xᵀ` over the rows, [`BasisGram::quad_rows`]). These are `σ_k²` up to that
    /// rounding, and make `global loss² + Σ tails` the exact `‖T − T̃‖²`.
    pub(crate) fn new(
        rect: Rect,
        pixels: Vec<u32>,
        x: MatRef<'_, f64>,
        spec: &Spectrum,
        k: usize,
        gram: &BasisGram,
        quad: f64,
    ) -> Leaf {
        let k = k.min(spec.sigma.len());
        let w = spec.coefficients(x, k);
        let e = (2.0 * x.squared_norm_l2() - quad).max(0.0);
        let wg = matmul(w.as_ref(), gram.g.as_ref());
        let mut tails = Vec::with_capacity(k + 1);
        let mut captured = 0.0;
        tails.push(e);
        for r in 0..k {
            let mut gain = 0.0;
            for j in 0..w.ncols() {
                gain += w[(r, j)] * (2.0 * w[(r, j)] - wg[(r, j)]);
            }
            captured += gain;
            tails.push((e - captured).max(0.0));
        }
        // Keeping every vector of a complete spectrum loses nothing.
        if k == spec.sigma.len() && spec.tails[k] == 0.0 && k > 0 {
            tails[k] = 0.0;
        }
        for j in (0..k).rev() {
            tails[j] = tails[j].max(tails[j + 1]);
        }
        Leaf {
            rect,
            pixels,
            u: to_f32_rows(spec.u.as_ref(), k),
            w: to_f32_rows(w.as_ref(), w.ncols()),
            sigma: spec.sigma[..k].to_vec(),
            tails,
        }
    }

    /// [`Leaf::new`] for a leaf whose rows `x` came from f32 products (`X̃`,
    /// [`crate::project::BasisF32`]): its vectors `U` are those of `X̃` (`spec`), rounded to the f32
    /// `Û` the model stores, and everything else is computed from the rows `T` themselves
    /// (`rows` of the tile's kept `tile`), so that the tails are the exact errors of the stored
    /// factors whatever the rounding of `X̃`:
    /// - the coefficients are `C = Ûᵀ T V_g` (`(Ûᵀ T) V_g`: `2k(p + N)s` flops for `s` lit
    ///   lights), the optimal ones for `Û` against the true `X = T V_g`, stored as the f32 `Ŵ`;
    /// - keeping `n` vectors reconstructs `T̃ = Û_n Ŵ_n V_gᵀ`, whose error
    ///   `‖T‖² − 2⟨C_n, Ŵ_n⟩ + ⟨(Û_nᵀ Û_n) ∘ (Ŵ_n G Ŵ_nᵀ), 1⟩` (with `G = V_gᵀ V_g`) holds the
    ///   global loss of these rows as well;
    /// - `tails[n]` is that error less the rows' estimated global loss (their [`SupportRows::est`],
    ///   which the tile's `loss2` sums), so that `loss2 + Σ tails` is the exact `‖T − T̃‖²`
    ///   and only its split into global and block parts is estimated. A tail can then be a
    ///   little below 0 (a leaf whose vectors capture all of its rows); none is clamped.
    #[expect(
        clippy::too_many_arguments,
        reason = "Leaf::new's arguments with the tile's kept rows and the basis beside them"
    )]
    pub(crate) fn exact(
        rect: Rect,
        pixels: Vec<u32>,
        rows: &[usize],
        tile: &SupportRows,
        spec: &Spectrum,
        k: usize,
        gram: &BasisGram,
        v: MatRef<'_, f64>,
    ) -> Leaf {
        let k = k.min(spec.sigma.len());
        let (p, s, big_n) = (rows.len(), tile.s, v.ncols());
        debug_assert_eq!(v.nrows(), s);
        let u = to_f32_rows(spec.u.as_ref(), k);
        let uh = Mat::<f64>::from_fn(p, k, |i, j| u[i * k + j] as f64);
        // Ûᵀ T, the rows converted to f64 a chunk at a time.
        const ROWS: usize = 512;
        let mut ut = Mat::<f64>::zeros(k, s);
        if k > 0 {
            for (c, chunk) in rows.chunks(ROWS).enumerate() {
                let mut t = Vec::with_capacity(chunk.len() * s);
                for &i in chunk {
                    t.extend(tile.t[i * s..(i + 1) * s].iter().map(|&x| x as f64));
                }
                let t = MatRef::from_row_major_slice(&t, chunk.len(), s);
                faer::linalg::matmul::matmul(
                    ut.as_mut(),
                    faer::Accum::Add,
                    uh.as_ref().subrows(c * ROWS, chunk.len()).transpose(),
                    t,
                    1.0,
                    par_for(k, chunk.len(), s),
                );
            }
        }
        let c = matmul(ut.as_ref(), v);
        let w = to_f32_rows(c.as_ref(), big_n);
        let wh = Mat::<f64>::from_fn(k, big_n, |i, j| w[i * big_n + j] as f64);
        let h = matmul(uh.as_ref().transpose(), uh.as_ref());
        let wg = matmul(wh.as_ref(), gram.g.as_ref());
        let m = matmul(wg.as_ref(), wh.as_ref().transpose());
        let norm2: f64 = rows.iter().map(|&i| tile.norm2[i]).sum();
        let est: f64 = rows.iter().map(|&i| tile.est[i]).sum();
        let mut tails = Vec::with_capacity(k + 1);
        let mut e = norm2;
        tails.push(e.max(0.0) - est);
        for r in 0..k {
            let mut cw = 0.0;
            for j in 0..big_n {
                cw += c[(r, j)] * wh[(r, j)];
            }
            let mut hm = 0.0;
            for i in 0..r {
                hm += h[(i, r)] * m[(i, r)];
            }
            e += -2.0 * cw + 2.0 * hm + h[(r, r)] * m[(r, r)];
            tails.push(e.max(0.0) - est);
        }
        Leaf {
            rect,
            pixels,
            u,
            w,
            sigma: spec.sigma[..k].to_vec(),
            tails,
        }
    }

    /// The leaf of a block of `tile` (its rows `rows` of the tile, covering `rect`, with
    /// spectrum `spec`), keeping the vectors of `ctx.keep`: exact from the tile's kept rows on
    /// the f32 route, else from the block's projected rows (`x` where they were gathered).
    pub(crate) fn of_block(
        tile: &ProjectedTile,
        px: &PixelRows<'_>,
        rect: Rect,
        rows: &[usize],
        spec: &Spectrum,
        x: Option<&Mat<f64>>,
        ctx: &BlockCtx<'_>,
    ) -> Leaf {
        let k = ctx.keep.vectors(&spec.tails, rows.len());
        let pixels = rows.iter().map(|&i| tile.pixels[i]).collect();
        if let (Some(kept), Some(v)) = (&tile.rows, ctx.v) {
            return Leaf::exact(rect, pixels, rows, kept, spec, k, ctx.gram, v);
        }
        let quad = rows.iter().map(|&i| tile.quad[i]).sum();
        let gathered;
        let x = match x {
            Some(x) => x,
            None => {
                gathered = px.gather(rows);
                &gathered
            }
        };
        Leaf::new(rect, pixels, x.as_ref(), spec, k, ctx.gram, quad)
    }

    /// Pixels `p`.
    pub(crate) fn p(&self) -> usize {
        self.pixels.len()
    }

    /// Vectors kept `k`.
    pub(crate) fn k(&self) -> usize {
        self.sigma.len()
    }
}

/// Each leaf's tails and pixel count, as the final truncation reads them.
pub(crate) fn tails_of(leaves: &[Leaf]) -> Vec<(&[f64], usize)> {
    leaves.iter().map(|l| (l.tails.as_slice(), l.p())).collect()
}

/// The model's block arrays, built from leaves truncated at one budget.
pub(crate) struct Assembled {
    pub blocks: Vec<Block>,
    pub pixels: Vec<u32>,
    pub u: Vec<f32>,
    pub w: Vec<f32>,
    pub sigma: Vec<f32>,
    /// `Σ tails_i[n_i]`: the exact squared block loss.
    pub loss2: f64,
}

/// Truncates every leaf to `budget` and concatenates the factors; blocks with no pixel are
/// dropped.
pub(crate) fn assemble(leaves: &[Leaf], budget: Budget, n_global: usize) -> Assembled {
    let mut a = Assembled {
        blocks: Vec::with_capacity(leaves.len()),
        pixels: Vec::new(),
        u: Vec::new(),
        w: Vec::new(),
        sigma: Vec::new(),
        loss2: 0.0,
    };
    for leaf in leaves.iter().filter(|l| l.p() > 0) {
        let n = budget.vectors(&leaf.tails, leaf.p());
        let k = leaf.k();
        a.loss2 += leaf.tails[n];
        a.blocks.push(Block {
            x0: leaf.rect.x0,
            y0: leaf.rect.y0,
            w: leaf.rect.w,
            h: leaf.rect.h,
            p: leaf.p() as u32,
            n: n as u32,
            pixel_offset: a.pixels.len() as u64,
            u_offset: a.u.len() as u64,
            w_offset: a.w.len() as u64,
            sigma_offset: a.sigma.len() as u64,
        });
        a.pixels.extend_from_slice(&leaf.pixels);
        for row in leaf.u.chunks(k.max(1)).take(leaf.p()) {
            a.u.extend_from_slice(&row[..n]);
        }
        a.w.extend_from_slice(&leaf.w[..n * n_global]);
        a.sigma.extend(leaf.sigma[..n].iter().map(|&s| s as f32));
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factor::{FactorPath, factor};
    use rand::{Rng, SeedableRng};

    /// The tails of a leaf built from f32-rounded rows `X̃` are the exact errors of the stored
    /// f32 factors against the rows themselves, global loss included, for every `n`: measured
    /// by reconstructing `Û_n Ŵ_n V_gᵀ` over whole rows (lights off the support too).
    #[test]
    fn exact_leaf_tails_are_the_errors_of_the_stored_factors() -> Result<(), crate::CompressError> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let (p, s, off, big_n) = (40, 24, 3, 10);
        // Rows of rank about 6 with a small full-rank part, spanning 10³ in scale.
        let basis: Vec<Vec<f64>> = (0..6)
            .map(|_| (0..s + off).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        let rows: Vec<Vec<f32>> = (0..p)
            .map(|i| {
                let scale = 10f64.powf((i % 4) as f64);
                (0..s + off)
                    .map(|j| {
                        let v: f64 = basis
                            .iter()
                            .enumerate()
                            .map(|(k, b)| b[j] / (k + 1) as f64)
                            .sum::<f64>()
                            + 1e-3 * rng.random_range(-1.0..1.0);
                        (v * scale) as f32
                    })
                    .collect()
            })
            .collect();
        // An orthonormal basis on the first `s` lights, rounded to f32 values.
        let a = Mat::<f64>::from_fn(s, big_n, |_, _| rng.random_range(-1.0..1.0));
        let q = a.qr().compute_thin_Q();
        let v = Mat::<f64>::from_fn(s, big_n, |i, j| q[(i, j)] as f32 as f64);
        let gram = BasisGram::of(v.as_ref());
        // X = T V exactly, then rounded as f32 products would leave it.
        let exact = Mat::<f64>::from_fn(p, big_n, |i, j| {
            (0..s).map(|l| rows[i][l] as f64 * v[(l, j)]).sum::<f64>()
        });
        let x = Mat::<f64>::from_fn(p, big_n, |i, j| {
            exact[(i, j)] * (1.0 + 1e-6 * rng.random_range(-1.0..1.0))
        });
        let spec = factor(x.as_ref(), FactorPath::Auto)?;
        let norm2: Vec<f64> = rows
            .iter()
            .map(|r| r.iter().map(|&t| t as f64 * t as f64).sum())
            .collect();
        let est: Vec<f64> = (0..p)
            .map(|i| norm2[i] - (0..big_n).map(|j| x[(i, j)] * x[(i, j)]).sum::<f64>())
            .collect();
        let tile = SupportRows {
            t: rows.iter().flat_map(|r| r[..s].iter().copied()).collect(),
            s,
            norm2: norm2.clone(),
            est: est.clone(),
        };
        let idx: Vec<usize> = (0..p).collect();
        let rect = Rect::default();
        let k = spec.sigma.len();
        let leaf = Leaf::exact(rect, vec![0; p], &idx, &tile, &spec, k, &gram, v.as_ref());
        assert_eq!(leaf.k(), k);
        let total: f64 = norm2.iter().sum();
        let est_sum: f64 = est.iter().sum();
        for n in 0..=k {
            let mut err = 0.0;
            for (i, row) in rows.iter().enumerate() {
                for (l, &t) in row.iter().enumerate() {
                    let mut r = 0.0;
                    if l < s {
                        for j in 0..big_n {
                            let y: f64 = (0..n)
                                .map(|c| leaf.u[i * k + c] as f64 * leaf.w[c * big_n + j] as f64)
                                .sum();
                            r += y * v[(l, j)];
                        }
                    }
                    err += (t as f64 - r).powi(2);
                }
            }
            let got = leaf.tails[n] + est_sum;
            assert!(
                (got - err).abs() <= 1e-12 * total,
                "n = {n}: tails say {got}, the factors lose {err} (‖T‖² {total})"
            );
        }
        // Every vector kept (`X̃` has full rank N): what is left is the global loss
        // `‖T − X V_gᵀ‖²` of the exact `X`, to the f32 rounding of `X̃` and the factors.
        let mut global = 0.0;
        for (i, row) in rows.iter().enumerate() {
            for (l, &t) in row.iter().enumerate() {
                let r: f64 = if l < s {
                    (0..big_n).map(|j| exact[(i, j)] * v[(l, j)]).sum()
                } else {
                    0.0
                };
                global += (t as f64 - r).powi(2);
            }
        }
        assert_eq!(k, big_n);
        assert!(
            (leaf.tails[k] + est_sum - global).abs() <= 1e-9 * total,
            "all {k} vectors lose {} beside the global loss {global}",
            leaf.tails[k] + est_sum
        );
        Ok(())
    }
}
