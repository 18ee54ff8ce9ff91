//! The rows of the pass over the tiles: the sampled ones from the global basis's cache, the μ
//! estimate's from its stash, the others traced by the source.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::basis::BasisCache;
use crate::fetch::{fetch_rows, sum_squares};
use crate::report::StageTimers;
use crate::runs::{IndexRun, gather_runs};
use crate::{CompressError, SourceError, TransportSource};

/// A source that serves the rows the global basis sampled from its cache and fetches the
/// others from `inner`: the pass over the tiles then traces only the unsampled pixels. The rows
/// are the very values `inner` gave, so the model is the same bit for bit.
pub(crate) struct CachedRows<'a> {
    pub inner: &'a dyn TransportSource,
    pub cache: Option<&'a BasisCache>,
    pub stash: RowStash,
}

/// Rows per source call of [`CachedRows::prefetch`].
const PREFETCH_CHUNK: usize = 128;

/// Unsampled rows traced for the μ estimate (its patches around sample points), kept until the
/// pass over the tiles asks for them once more, so that they are traced once. While `keeping`, traced rows are kept and kept ones are copied; after it,
/// a kept row is handed out once and dropped.
#[derive(Default)]
pub(crate) struct RowStash {
    rows: Mutex<HashMap<u32, Vec<f32>>>,
    keeping: AtomicBool,
}

impl RowStash {
    /// Starts or stops keeping traced rows.
    pub(crate) fn keep(&self, on: bool) {
        self.keeping.store(on, Ordering::Relaxed);
    }

    fn rows(&self) -> MutexGuard<'_, HashMap<u32, Vec<f32>>> {
        self.rows.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl TransportSource for CachedRows<'_> {
    fn width(&self) -> usize {
        self.inner.width()
    }
    fn height(&self) -> usize {
        self.inner.height()
    }
    fn lights(&self) -> usize {
        self.inner.lights()
    }
    fn active(&self, pixel: usize) -> bool {
        self.inner.active(pixel)
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), SourceError> {
        let Some(cache) = self.cache else {
            return self.inner.rows(pixels, out);
        };
        let l = self.inner.lights();
        let mut missing = Vec::new();
        for (k, &p) in pixels.iter().enumerate() {
            if !cache.rows().row(p, &mut out[k * l..(k + 1) * l]) {
                missing.push(k);
            }
        }
        let keeping = self.stash.keeping.load(Ordering::Relaxed);
        {
            let mut kept = self.stash.rows();
            if !kept.is_empty() {
                missing.retain(|&k| {
                    let p = pixels[k];
                    let row = if keeping {
                        kept.get(&p).cloned()
                    } else {
                        kept.remove(&p)
                    };
                    match row {
                        Some(r) => {
                            out[k * l..(k + 1) * l].copy_from_slice(&r);
                            false
                        }
                        None => true,
                    }
                });
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        if missing.len() == pixels.len() {
            self.inner.rows(pixels, out)?;
        } else {
            let wanted: Vec<u32> = missing.iter().map(|&k| pixels[k]).collect();
            let mut buf = vec![0.0f32; wanted.len() * l];
            self.inner.rows(&wanted, &mut buf)?;
            for (m, &k) in missing.iter().enumerate() {
                out[k * l..(k + 1) * l].copy_from_slice(&buf[m * l..(m + 1) * l]);
            }
        }
        if keeping {
            let mut kept = self.stash.rows();
            for &k in &missing {
                kept.insert(pixels[k], out[k * l..(k + 1) * l].to_vec());
            }
        }
        Ok(())
    }
}

impl CachedRows<'_> {
    /// Traces, once each, the rows of `pixels` that neither the sample's cache nor the stash
    /// holds, and puts them in the stash (which must be keeping, [`RowStash::keep`]), in
    /// chunks of [`PREFETCH_CHUNK`] fetched in parallel, each chunk's time inside the source
    /// added to `rows` (summed over threads, as the other fetches). Callers that then ask
    /// for overlapping sets of rows from several threads at once (the μ estimate's patches
    /// around nearby centres) find them all here: without it, two of them could both miss a
    /// row and trace it twice.
    pub(crate) fn prefetch(&self, pixels: &[u32], rows: &AtomicU64) -> Result<(), CompressError> {
        let Some(cache) = self.cache else {
            return Ok(());
        };
        let l = self.inner.lights();
        let wanted: Vec<u32> = {
            let kept = self.stash.rows();
            let mut seen = std::collections::HashSet::new();
            pixels
                .iter()
                .copied()
                .filter(|p| !cache.rows().contains(*p) && !kept.contains_key(p))
                .filter(|&p| seen.insert(p))
                .collect()
        };
        // Every chunk's result, in order: the error reported is the first chunk's that failed,
        // whatever the schedule.
        let fetched: Vec<Result<(), CompressError>> = wanted
            .par_chunks(PREFETCH_CHUNK)
            .map(|chunk| {
                let t0 = Instant::now();
                let fetched = fetch_rows(self.inner, chunk);
                StageTimers::add(rows, t0);
                let buf = fetched?;
                let mut kept = self.stash.rows();
                for (&p, row) in chunk.iter().zip(buf.chunks_exact(l)) {
                    kept.insert(p, row.to_vec());
                }
                Ok(())
            })
            .collect();
        fetched.into_iter().collect()
    }

    /// The rows of `pixels` on the lights of `support` (ascending, as its runs
    /// `support_runs`): row `k` at `t[k s .. (k + 1) s]` (`t` must be zero), and each whole
    /// row's squared norm pushed onto `norm2` ([`sum_squares`] of the full row). A cached row
    /// goes from its batch's lights to the support directly, without its full `l` entries;
    /// the others are fetched from the source. Returns the time spent in that fetch, which the
    /// caller counts as the source's rather than its own.
    pub(crate) fn rows_on_support(
        &self,
        pixels: &[u32],
        support_runs: &[IndexRun],
        t: &mut [f32],
        norm2: &mut Vec<f64>,
    ) -> Result<Duration, CompressError> {
        let l = self.inner.lights();
        let s: usize = support_runs.iter().map(|r| r.len).sum();
        debug_assert_eq!(t.len(), pixels.len() * s);
        let first = norm2.len();
        norm2.resize(first + pixels.len(), 0.0);
        let mut missing = Vec::new();
        for (k, &p) in pixels.iter().enumerate() {
            let row = &mut t[k * s..(k + 1) * s];
            match self
                .cache
                .and_then(|c| c.rows().row_on_support(p, support_runs, row))
            {
                Some(n2) => norm2[first + k] = n2,
                None => missing.push(k),
            }
        }
        if missing.is_empty() {
            return Ok(Duration::ZERO);
        }
        let wanted: Vec<u32> = missing.iter().map(|&k| pixels[k]).collect();
        let t0 = Instant::now();
        let buf = fetch_rows(self, &wanted)?;
        let fetching = t0.elapsed();
        for (row, &k) in buf.chunks_exact(l).zip(&missing) {
            norm2[first + k] = sum_squares(row);
            gather_runs(row, support_runs, &mut t[k * s..(k + 1) * s]);
        }
        Ok(fetching)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::index_runs;
    use crate::test_matrices::dense;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// A cached row served on the basis support ([`CachedRows::rows_on_support`]) is the
    /// full row gathered, and its squared norm is [`sum_squares`] of the full row to the bit,
    /// as for a row traced again: for lit runs that start and end anywhere (`l = 75`), entries
    /// from 10⁻²⁰ to 10¹⁰, lights the support lacks and support lights no row reaches; rows the
    /// sample did not take come from the source, as they are.
    #[test]
    fn rows_on_the_support_are_the_full_rows_gathered_to_the_bit() {
        let (w, h, l) = (8usize, 6usize, 75usize);
        let mut rng = Pcg64::seed_from_u64(8);
        let lit = |p: usize, j: usize| match j {
            3..9 | 13..=39 | 71..75 => true,
            41..43 => p.is_multiple_of(3),
            60..66 => p % 2 == 1,
            _ => false,
        };
        let src = dense(w, h, l, |p, j| {
            if !lit(p, j) {
                return 0.0;
            }
            let e = rng.random_range(-20.0f32..10.0);
            rng.random_range(0.5f32..1.0) * 10f32.powf(e)
        });
        let active: Vec<u32> = (0..(w * h) as u32).collect();
        let mut c = BasisCache::new(&active, l, 3);
        c.grow_to(&src, 20, &|_, _| {}).expect("rows");
        let cached = c.rows().kept();
        assert!(cached > 0 && cached < w * h, "{cached} rows cached");
        let rows = CachedRows {
            inner: &src,
            cache: Some(&c),
            stash: Default::default(),
        };
        // Lights 41 and 42 are off the support; 50–55 are on it but lit by no row.
        let support: Vec<usize> = (0..l).filter(|j| !(41..43).contains(j)).collect();
        let runs = index_runs(&support);
        let s = support.len();
        let mut t = vec![0.0f32; w * h * s];
        let mut norm2 = Vec::new();
        rows.rows_on_support(&active, &runs, &mut t, &mut norm2)
            .expect("rows");
        for (p, (got, &n2)) in t.chunks_exact(s).zip(&norm2).enumerate() {
            let full = &src.t[p * l..(p + 1) * l];
            let want: Vec<f32> = support.iter().map(|&j| full[j]).collect();
            assert_eq!(got, want.as_slice(), "pixel {p}");
            assert_eq!(n2.to_bits(), sum_squares(full).to_bits(), "pixel {p}");
        }
    }
}
