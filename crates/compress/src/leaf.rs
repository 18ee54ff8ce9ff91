//! Leaves of every method (blocks, clusters) and the final truncation that makes the error
//! guarantee exact.
//!
//! `‖T‖_F` and the global loss are only known once every row has been seen, so a streamed
//! method decides its block structure with the sample's estimate of the per-pixel budget and
//! keeps, per leaf, the vectors it would need for a budget `KEEP` times smaller together with
//! the exact tail energies `tails[j] = Σ_{k ≥ j} σ_k²`. After the pass the exact budget `B` is
//! known and [`choose_tau`] picks the largest per-pixel threshold `τ` whose truncation
//! (`n_i = min { j : tails_i[j] ≤ τ p_i }`) has total loss `Σ tails_i[n_i] ≤ B`, so the blocks
//! share the budget in proportion to their pixel count (DESIGN §5.4) and the reported error is
//! the exact sum of discarded singular values. If even the kept vectors cannot meet `B`, the
//! caller re-runs the pass with the exact budget.

use faer::{Mat, MatRef};

use crate::basis::BasisGram;
use crate::linalg::{Spectrum, matmul, par_for, to_f32_rows};
use crate::model::Block;
use crate::rows::Rect;
use crate::rows::TileRows;

/// The ratio between the estimated per-pixel budget and the one whose vectors a streamed leaf
/// keeps: room for the sample to underestimate the global loss by up to half of the blocks'
/// budget (about half of itself, since the two shares are near equal). The held-out estimate
/// was 11 % above the exact loss on the default scene (256², R = 32), and a sample of every row
/// makes it exact; beyond that the pass runs again with the exact budget. 0.5 rather than 0.25:
/// the leaves' exact tails ([`Leaf::exact`]) cost in proportion to the vectors kept, 4687 of
/// which the default scene's 125 leaves kept for the 2212 they use at 0.25.
pub(crate) const KEEP: f64 = 0.5;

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
    /// [`crate::rows::Basis32`]): its vectors `U` are those of `X̃` (`spec`), rounded to the f32
    /// `Û` the model stores, and everything else is computed from the rows `T` themselves
    /// (`rows` of the tile's kept `tile`), so that the tails are the exact errors of the stored
    /// factors whatever the rounding of `X̃`:
    /// - the coefficients are `C = Ûᵀ T V_g` (`(Ûᵀ T) V_g`: `2k(p + N)s` flops for `s` lit
    ///   lights: on the default scene, with 4687 vectors kept over 125 leaves, about a sixth of
    ///   the projection's flops, 1.2–1.4 thread-seconds), the
    ///   optimal ones for `Û` against the true `X = T V_g`, stored as the f32 `Ŵ`;
    /// - keeping `n` vectors reconstructs `T̃ = Û_n Ŵ_n V_gᵀ`, whose error
    ///   `‖T‖² − 2⟨C_n, Ŵ_n⟩ + ⟨(Û_nᵀ Û_n) ∘ (Ŵ_n G Ŵ_nᵀ), 1⟩` (with `G = V_gᵀ V_g`) holds the
    ///   global loss of these rows as well;
    /// - `tails[n]` is that error less the rows' estimated global loss (their [`TileRows::est`],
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
        tile: &TileRows,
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

    pub(crate) fn p(&self) -> usize {
        self.pixels.len()
    }

    pub(crate) fn k(&self) -> usize {
        self.sigma.len()
    }

    /// Vectors kept at per-pixel threshold `tau` (clamped to the `k` stored).
    pub(crate) fn n_at(&self, tau: f64) -> usize {
        let budget = tau * self.p() as f64;
        self.tails
            .iter()
            .position(|&t| t <= budget)
            .unwrap_or(self.k())
    }
}

fn loss_at(leaves: &[Leaf], tau: f64) -> f64 {
    leaves.iter().map(|l| l.tails[l.n_at(tau)]).sum()
}

/// Largest per-pixel threshold whose truncation loses at most `budget` (squared); `None` when
/// the stored vectors cannot meet it.
pub(crate) fn choose_tau(leaves: &[Leaf], budget: f64) -> Option<f64> {
    if loss_at(leaves, 0.0) > budget {
        return None;
    }
    let hi0 = leaves
        .iter()
        .map(|l| l.tails[0] / l.p().max(1) as f64)
        .fold(0.0, f64::max);
    if loss_at(leaves, hi0) <= budget {
        return Some(hi0);
    }
    let (mut lo, mut hi) = (0.0, hi0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if loss_at(leaves, mid) <= budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// The model's block arrays, built from leaves truncated at `tau`.
pub(crate) struct Assembled {
    pub blocks: Vec<Block>,
    pub pixels: Vec<u32>,
    pub u: Vec<f32>,
    pub w: Vec<f32>,
    pub sigma: Vec<f32>,
    /// `Σ tails_i[n_i]`: the exact squared block loss.
    pub loss2: f64,
}

/// Truncates every leaf at `tau` and concatenates the factors; blocks with no pixel are dropped.
pub(crate) fn assemble(leaves: &[Leaf], tau: f64, n_global: usize) -> Assembled {
    let mut a = Assembled {
        blocks: Vec::with_capacity(leaves.len()),
        pixels: Vec::new(),
        u: Vec::new(),
        w: Vec::new(),
        sigma: Vec::new(),
        loss2: 0.0,
    };
    for leaf in leaves.iter().filter(|l| l.p() > 0) {
        let n = leaf.n_at(tau);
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
    use crate::linalg::{FactorPath, factor};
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
        let tile = TileRows {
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
