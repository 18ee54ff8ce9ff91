//! When the sample of the global basis stops growing: N must settle as the sample grows
//! (default energy), and the sample must leave the blocks their share of the error budget.

use crate::CompressError;
use crate::basis::COLD_SAMPLE;
use crate::budget::no_budget;

/// Default largest relative change of N over the last growth of the sample for N to count
/// as stable (default energy, [`crate::CompressSettings::n_stable`]): while N moves more, the
/// sample grows ([`FIRST_GROWTH`]-fold the first time from a small first sample, then
/// doubling, up to every active row).
pub const N_STABLE: f64 = 0.1;

/// The first growth of the sample for N's stability is fourfold where the sample it grows
/// from has at most [`COLD_SAMPLE`] rows; later ones, and every growth from a larger sample,
/// double. A fitted sample size costs a subspace iteration priced by its block width, not by
/// its rows, so skipping a size saves one iteration of the chain, and comparing N over a
/// fourfold growth is the stricter test of stability. It trades that iteration against a
/// larger last sample; `cargo bench -p compress --bench stages` (`basis_eigen`) times it.
pub const FIRST_GROWTH: usize = 4;

/// The sample stops doubling for N's stability at this many rows (the held-out rows it keeps
/// cost `⅕ s l` f64: 2 GB at l = 6144); doublings for the budget may go on to every row.
pub const STABLE_SAMPLE_MAX: usize = 65536;

/// Whether the last two sample sizes in `history` (`[rows, N]`, see
/// [`crate::CompressReport::n_by_sample`]) gave Ns within `tol` (relative) of each other;
/// always with an infinite `tol`.
pub(crate) fn n_is_stable(history: &[[usize; 2]], tol: f64) -> bool {
    if tol.is_infinite() {
        return true;
    }
    match history {
        [.., [_, a], [_, b]] if *a > 0 && *b > 0 => {
            (*b as f64 - *a as f64).abs() <= tol * *a as f64
        }
        _ => false,
    }
}

/// The sample size after `rows` for N's stability: [`FIRST_GROWTH`] times `rows` for the
/// first growth (`first`) of a cold-started sample, else twice `rows`.
pub(crate) fn grown(rows: usize, first: bool) -> usize {
    let growth = if first && rows <= COLD_SAMPLE {
        FIRST_GROWTH
    } else {
        2
    };
    rows.saturating_mul(growth)
}

/// Why an attempt ends before its pass over the tiles; a checkpoint keeps only this of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Stop {
    /// N moved by more than [`N_STABLE`] with the last growth: a larger sample.
    Grow,
    /// The (estimated) global loss `loss2` of `‖T‖² ≈ norm2` leaves the blocks too little of
    /// the budget: a larger sample with the default energy, else the error.
    NoBudget {
        /// Estimated squared global loss.
        loss2: f64,
        /// Estimated `‖T‖²`.
        norm2: f64,
    },
}

impl Stop {
    /// `Ok(None)` (grow the sample) or the error [`crate::compress`] retries on.
    pub(crate) fn into_result<T>(self, tolerance: f64) -> Result<Option<T>, CompressError> {
        match self {
            Stop::Grow => Ok(None),
            Stop::NoBudget { loss2, norm2 } => Err(no_budget(loss2, norm2, tolerance)),
        }
    }
}

/// What the sample says about the error budget before the pass over the tiles.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SampleVerdict {
    /// The sample's estimate of the squared global loss.
    pub loss2: f64,
    /// The sample's estimate of `‖T‖²`.
    pub norm2: f64,
    /// Whether the loss was estimated on held-out rows (the sample is not every row).
    pub held_out: bool,
    /// Whether the sample grows for N's stability.
    pub grows: bool,
}

/// Whether an attempt stops before the pass: its sample grows for N's stability (checked
/// first: a short budget would only ask for the same larger sample), or its estimated global
/// loss leaves too little of the budget `ε² ‖T‖²` (`eps2`): with a given energy (`given`)
/// any overrun, with the default energy a held-out estimate that leaves the blocks less than a
/// tenth of it.
pub(crate) fn stop_of(v: SampleVerdict, given: bool, eps2: f64) -> Option<Stop> {
    if v.grows {
        return Some(Stop::Grow);
    }
    let (loss2, norm2) = (v.loss2, v.norm2);
    let budget_est = eps2 * norm2 - loss2;
    let short = if given {
        budget_est < -1e-12 * norm2
    } else {
        v.held_out && budget_est < 0.1 * eps2 * norm2
    };
    short.then_some(Stop::NoBudget { loss2, norm2 })
}
