//! The sample the global basis is fitted to: a nested stratified random sample of the active
//! pixels, and every sampled row kept as f32 so that a larger sample only fetches its new rows
//! and the pass over the tiles does not trace the sampled rows again.

use std::collections::HashMap;

use faer::Mat;
use rand::Rng;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use crate::dense::{F32_FLOOR, col_slice_mut, scale_of};
use crate::runs::{IndexRun, scatter_runs};

/// One sampled row in `HOLD` is held out of the fit to estimate the global loss.
pub(crate) const HOLD: usize = 5;

/// Whether the `k`-th sampled row (in sampling order) is held out of the fit.
pub(crate) fn held_out(k: usize) -> bool {
    k % HOLD == HOLD - 1
}

/// One stratum `[lo, hi)` of the active pixels with the index of its sampled pixel.
#[derive(Clone, Copy)]
struct Cell {
    lo: usize,
    hi: usize,
    chosen: usize,
}

/// The strata of a nested stratified sample of the active pixels: bands of the image in raster
/// order, one sampled pixel each; each doubling splits every stratum in two and draws a pixel
/// in the half without one, so every sample contains the smaller ones.
pub(crate) struct Strata {
    active: Vec<u32>,
    cells: Vec<Cell>,
    taken: Vec<bool>,
}

impl Strata {
    /// No stratum yet over the `active` pixels.
    pub(crate) fn new(active: &[u32]) -> Strata {
        Strata {
            active: active.to_vec(),
            cells: Vec::new(),
            taken: vec![false; active.len()],
        }
    }

    /// Active pixels `P`.
    pub(crate) fn active(&self) -> usize {
        self.active.len()
    }

    /// The pixels to add to a sample of `have` pixels for one of at least `target` (all active
    /// pixels when `target ≥ P`), drawn from `rng`.
    pub(crate) fn grow(&mut self, have: usize, target: usize, rng: &mut Pcg64) -> Vec<u32> {
        let p = self.active.len();
        let mut new: Vec<usize> = Vec::new();
        if target >= p {
            new.extend((0..p).filter(|&i| !self.taken[i]));
        } else if self.cells.is_empty() {
            for k in 0..target {
                let lo = k * p / target;
                let hi = ((k + 1) * p / target).max(lo + 1);
                let chosen = rng.random_range(lo..hi);
                self.cells.push(Cell { lo, hi, chosen });
                new.push(chosen);
            }
        } else {
            while have + new.len() < target {
                let before = new.len();
                self.split_cells(rng, &mut new);
                if new.len() == before {
                    break;
                }
            }
        }
        let new: Vec<usize> = new.into_iter().filter(|&i| !self.taken[i]).collect();
        for &i in &new {
            self.taken[i] = true;
        }
        new.iter().map(|&i| self.active[i]).collect()
    }

    /// Splits every stratum of at least two pixels in two, drawing a pixel in the half
    /// without one (pushed onto `new`).
    fn split_cells(&mut self, rng: &mut Pcg64, new: &mut Vec<usize>) {
        let mut cells = Vec::with_capacity(2 * self.cells.len());
        for c in &self.cells {
            if c.hi - c.lo < 2 {
                cells.push(*c);
                continue;
            }
            let mid = (c.lo + c.hi) / 2;
            let (lo_half, hi_half) = ((c.lo, mid), (mid, c.hi));
            let (own, other) = if c.chosen < mid {
                (lo_half, hi_half)
            } else {
                (hi_half, lo_half)
            };
            let pick = rng.random_range(other.0..other.1);
            cells.push(Cell {
                lo: own.0,
                hi: own.1,
                chosen: c.chosen,
            });
            cells.push(Cell {
                lo: other.0,
                hi: other.1,
                chosen: pick,
            });
            new.push(pick);
        }
        cells.sort_by_key(|c| c.lo);
        self.cells = cells;
    }
}

/// One batch of sampled rows, kept as f32 on the lights the batch reaches: the held-out rows
/// for the loss estimate, and (under the cache's cap) every row for the pass over the tiles.
pub(crate) struct Batch {
    /// The lights with a non-zero entry in some row of the batch, ascending.
    pub cols: Vec<usize>,
    /// `cols` as runs of consecutive lights.
    pub runs: Vec<IndexRun>,
    /// `rows × cols.len()`, row-major.
    pub data: Vec<f32>,
    /// The rows of `data` that are held out.
    pub hold: Vec<usize>,
    /// `‖t‖²` of each row of `data` over all its lights ([`crate::fetch::sum_squares`]).
    pub norm2: Vec<f64>,
}

impl Batch {
    /// Row `r` of the batch on its lights.
    fn row(&self, r: usize) -> &[f32] {
        let a = self.cols.len();
        &self.data[r * a..(r + 1) * a]
    }

    /// The held-out rows as f64 on the lights of a support (`pos` from
    /// [`crate::basis::gram::positions`]), transposed (`support × rows`). Entries off the
    /// support are dropped: the support is either every lit light or the lights where the
    /// basis has non-zero rows, and `H V = H[:, s] V[s, :]` either way.
    pub(crate) fn held_out_t(&self, pos: &[usize], a: usize) -> Mat<f64> {
        self.held_out_t_as(pos, a, |x| x as f64)
    }

    /// [`Batch::held_out_t`] in f32, scaled by a power of two to a largest entry in `[½, 1)`
    /// with the entries below [`F32_FLOOR`] set to zero: `(Hᵀ · 2^-e, e)`.
    pub(crate) fn held_out_t32(&self, pos: &[usize], a: usize) -> (Mat<f32>, i32) {
        let big = self
            .hold
            .iter()
            .flat_map(|&r| self.row(r))
            .fold(0.0f32, |m, &x| m.max(x.abs()));
        let (exp, scale) = scale_of(big as f64);
        let ht = self.held_out_t_as(pos, a, |x| {
            let v = x as f64 * scale;
            if v.abs() < F32_FLOOR { 0.0 } else { v as f32 }
        });
        (ht, exp)
    }

    /// [`Batch::held_out_t`] with each entry through `f`.
    fn held_out_t_as<T>(&self, pos: &[usize], a: usize, f: impl Fn(f32) -> T + Sync) -> Mat<T>
    where
        T: faer::traits::ComplexField + Send,
    {
        // One column per held-out row, so that the rows fill in parallel.
        let mut ht = Mat::<T>::zeros(a, self.hold.len());
        ht.as_mut()
            .par_col_iter_mut()
            .zip(self.hold.par_iter())
            .for_each(|(col, &r)| {
                let to = col_slice_mut(col);
                for (&j, &x) in self.cols.iter().zip(self.row(r)) {
                    if let Some(&c) = pos.get(j).filter(|&&c| c != usize::MAX) {
                        to[c] = f(x);
                    }
                }
            });
        ht
    }
}

/// Every sampled row by batch, and where each sampled pixel's row is; with the sample's
/// energies, split into fitted and held-out rows.
pub(crate) struct SampleRows {
    batches: Vec<Batch>,
    at: HashMap<u32, (u32, u32)>,
    bytes: usize,
    /// Bytes of rows kept beyond the held-out ones ([`crate::ROW_CACHE_MAX_BYTES`]).
    pub(crate) cap: usize,
    /// Fitted rows and their `‖F‖²`.
    pub fit_rows: usize,
    pub norm2_fit: f64,
    /// Held-out rows and their `‖H‖²`.
    pub hold_rows: usize,
    pub norm2_hold: f64,
    /// The largest magnitude of any sampled entry.
    pub max_abs: f32,
}

impl SampleRows {
    /// No row yet; rows past `cap` bytes keep only their held-out ones.
    pub(crate) fn new(cap: usize) -> SampleRows {
        SampleRows {
            batches: Vec::new(),
            at: HashMap::new(),
            bytes: 0,
            cap,
            fit_rows: 0,
            norm2_fit: 0.0,
            hold_rows: 0,
            norm2_hold: 0.0,
            max_abs: 0.0,
        }
    }

    /// The batches, in sampling order.
    pub(crate) fn batches(&self) -> &[Batch] {
        &self.batches
    }

    /// Whether the row of `pixel` is kept.
    pub(crate) fn contains(&self, pixel: u32) -> bool {
        self.at.contains_key(&pixel)
    }

    /// Rows kept.
    #[cfg(test)]
    pub(crate) fn kept(&self) -> usize {
        self.at.len()
    }

    /// Bytes of rows kept.
    #[cfg(test)]
    pub(crate) fn bytes(&self) -> usize {
        self.bytes
    }

    /// Keeps the batch of `pixels` (every row while the cache is under its cap; past it, only
    /// the held-out rows: the loss estimate needs them, and the fitted ones are traced again
    /// by the tile pass).
    pub(crate) fn push(&mut self, pixels: &[u32], batch: Batch) {
        let b = self.batches.len() as u32;
        let a = batch.cols.len();
        let kept = if self.bytes + 4 * batch.data.len() <= self.cap {
            for (k, &p) in pixels.iter().enumerate() {
                self.at.insert(p, (b, k as u32));
            }
            batch
        } else {
            let mut held = Vec::with_capacity(batch.hold.len() * a);
            let mut norm2 = Vec::with_capacity(batch.hold.len());
            for (k, &i) in batch.hold.iter().enumerate() {
                held.extend_from_slice(batch.row(i));
                norm2.push(batch.norm2[i]);
                self.at.insert(pixels[i], (b, k as u32));
            }
            Batch {
                data: held,
                hold: (0..batch.hold.len()).collect(),
                norm2,
                ..batch
            }
        };
        self.bytes += 4 * kept.data.len();
        self.batches.push(kept);
    }

    /// The row of a sampled pixel into `out` (length `l`), or `false` when it is not kept.
    pub(crate) fn row(&self, pixel: u32, out: &mut [f32]) -> bool {
        let Some(&(b, r)) = self.at.get(&pixel) else {
            return false;
        };
        let k = &self.batches[b as usize];
        scatter_runs(k.row(r as usize), &k.runs, out);
        true
    }

    /// The kept row of `pixel` on the lights of `support_runs`, written into `row` (which
    /// must be zero: only the row's lit runs are written), and its squared norm; `None` when
    /// it is not kept.
    pub(crate) fn row_on_support(
        &self,
        pixel: u32,
        support_runs: &[IndexRun],
        row: &mut [f32],
    ) -> Option<f64> {
        let &(b, r) = self.at.get(&pixel)?;
        let k = &self.batches[b as usize];
        let vals = k.row(r as usize);
        // The intersection of the batch's runs with the support's, both ascending in light.
        let (mut i, mut j) = (0, 0);
        while i < k.runs.len() && j < support_runs.len() {
            let (x, y) = (k.runs[i], support_runs[j]);
            let lo = x.from.max(y.from);
            let hi = (x.from + x.len).min(y.from + y.len);
            if lo < hi {
                row[y.at + lo - y.from..y.at + hi - y.from]
                    .copy_from_slice(&vals[x.at + lo - x.from..x.at + hi - x.from]);
            }
            if x.from + x.len <= y.from + y.len {
                i += 1;
            } else {
                j += 1;
            }
        }
        Some(k.norm2[r as usize])
    }
}
