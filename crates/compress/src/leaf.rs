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

use faer::MatRef;

use crate::basis::BasisGram;
use crate::linalg::{Spectrum, matmul, to_f32_rows};
use crate::model::Block;
use crate::rows::Rect;

/// The ratio between the estimated per-pixel budget and the one whose vectors a streamed leaf
/// keeps (room for the sample to underestimate the global loss by up to 75 %).
pub(crate) const KEEP: f64 = 0.25;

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
