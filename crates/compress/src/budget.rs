//! The error budget (docs/design.md §5.4) and the truncation rule: how many vectors each block
//! keeps.
//!
//! The guarantee is `‖T − T̃‖_F ≤ ε ‖T‖_F`. The global basis loses `‖T (I − V_g V_gᵀ)‖²`; the
//! rest, `B = ε² ‖T‖² − ‖T (I − V_g V_gᵀ)‖²`, goes to the blocks. A block of `p` pixels whose
//! spectrum has the tails `tails[n] = Σ_{k ≥ n} σ_k²` may lose `τ p`: it keeps the fewest
//! vectors with `tails[n] ≤ τ p` (eq. 2), so the blocks share `B` in proportion to their pixel
//! count. Every method picks `n` through [`Budget::vectors`]: the quadtree's split decisions
//! (the d-metric compares the `n` of a block and of its children), the fixed blocks, the
//! clusters and the μ estimate.
//!
//! `‖T‖_F` and the global loss are only known once every row has been seen, so the pass over
//! the tiles works with the sample's estimate of `τ`, each leaf keeping the vectors of a
//! [`KEEP`] times smaller one with its exact tails; [`final_threshold`] then sets the exact
//! `τ` on all leaves at once.

use crate::CompressError;
use crate::factor::smallest_n;

/// A per-pixel allowance `τ` of squared error: a block of `p` pixels may lose `τ p`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Budget {
    tau: f64,
}

impl Budget {
    /// The allowance of `tau` per pixel.
    pub(crate) fn per_pixel(tau: f64) -> Budget {
        Budget { tau }
    }

    /// `τ`.
    pub(crate) fn tau(self) -> f64 {
        self.tau
    }

    /// The allowance `factor` times smaller or larger.
    pub(crate) fn scaled(self, factor: f64) -> Budget {
        Budget {
            tau: factor * self.tau,
        }
    }

    /// The smaller of two allowances.
    pub(crate) fn tighter(self, other: Budget) -> Budget {
        Budget {
            tau: self.tau.min(other.tau),
        }
    }

    /// The squared error a block of `p` pixels may lose: `τ p`.
    pub(crate) fn allowance(self, p: usize) -> f64 {
        self.tau * p as f64
    }

    /// The vectors a block of `p` pixels keeps: the fewest `n` with `tails[n] ≤ τ p` (all of
    /// them when none is, `tails.len() − 1`), for the tails of its spectrum
    /// (`tails[n] = Σ_{k ≥ n} σ_k²`, non-increasing).
    pub(crate) fn vectors(self, tails: &[f64], p: usize) -> usize {
        smallest_n(tails, self.allowance(p))
    }
}

/// The ratio between the estimated per-pixel budget and the one whose vectors a streamed leaf
/// keeps: room for the sample to underestimate the global loss by up to half of the blocks'
/// budget (about half of itself, since the two shares are near equal); beyond that the pass
/// runs again with the exact budget. Smaller values keep more spare vectors, whose exact tails
/// cost in proportion to their count.
pub(crate) const KEEP: f64 = 0.5;

/// Exact sums over all active rows.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Sums {
    /// `‖T‖²_F`.
    pub norm2: f64,
    /// `‖T (I − V_g V_gᵀ)‖²_F`.
    pub loss2: f64,
}

impl Sums {
    /// Adds another part's sums.
    pub(crate) fn add(&mut self, other: Sums) {
        self.norm2 += other.norm2;
        self.loss2 += other.loss2;
    }
}

/// The error for a global loss `loss2` of `‖T‖² = norm2` that leaves the blocks nothing.
pub(crate) fn no_budget(loss2: f64, norm2: f64, tolerance: f64) -> CompressError {
    CompressError::NoBlockBudget {
        global_rel: (loss2 / norm2.max(f64::MIN_POSITIVE)).sqrt(),
        tolerance,
    }
}

/// The per-pixel budget the sample estimates: `(ε² ‖T‖² − loss²) / P` from the estimates
/// `norm2` and `loss2`, at least 0.
pub(crate) fn estimated(eps2: f64, norm2: f64, loss2: f64, active: usize) -> Budget {
    let blocks = eps2 * norm2 - loss2;
    Budget::per_pixel(blocks.max(0.0) / active as f64)
}

/// The blocks' exact squared budget `ε² ‖T‖² − ‖T (I − V Vᵀ)‖²`, refusing when the global
/// loss alone exceeds the tolerance (up to 1e-12 of ‖T‖², f64 rounding of the sums).
pub(crate) fn exact(s: &Sums, eps2: f64, tolerance: f64) -> Result<f64, CompressError> {
    let b = eps2 * s.norm2 - s.loss2;
    if b < -1e-12 * s.norm2 {
        return Err(no_budget(s.loss2, s.norm2, tolerance));
    }
    // 1e-12 ‖T‖² of slack for the rounding of the f64 sums (so that ε = 1 gives the empty model).
    Ok(b.max(0.0) + 1e-12 * s.norm2)
}

/// The exact budget spread evenly over the `active` pixels.
pub(crate) fn exact_per_pixel(budget: f64, active: usize) -> Budget {
    Budget::per_pixel(budget / active as f64)
}

/// The squared loss of truncating blocks `(tails, p)` at `b`.
fn loss_at(blocks: &[(&[f64], usize)], b: Budget) -> f64 {
    blocks.iter().map(|&(t, p)| t[b.vectors(t, p)]).sum()
}

/// The largest per-pixel allowance whose truncation of the blocks `(tails, p)` (each with the
/// tails of the vectors it kept) loses at most `budget` (squared) in all; `None` when the kept
/// vectors cannot meet it.
pub(crate) fn final_threshold(blocks: &[(&[f64], usize)], budget: f64) -> Option<Budget> {
    if loss_at(blocks, Budget::per_pixel(0.0)) > budget {
        return None;
    }
    let hi0 = blocks
        .iter()
        .map(|&(t, p)| t[0] / p.max(1) as f64)
        .fold(0.0, f64::max);
    if loss_at(blocks, Budget::per_pixel(hi0)) <= budget {
        return Some(Budget::per_pixel(hi0));
    }
    let (mut lo, mut hi) = (0.0, hi0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if loss_at(blocks, Budget::per_pixel(mid)) <= budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(Budget::per_pixel(lo))
}
