//! Fetching transport rows from a [`TransportSource`], checked for non-finite entries.

use std::sync::atomic::AtomicU64;
use std::time::Instant;

use crate::report::StageTimers;
use crate::{CompressError, TransportSource};

/// Fetches the rows of `pixels` (row-major, `pixels.len() × l`, zero where the source writes
/// nothing) and rejects non-finite entries.
pub(crate) fn fetch_rows(
    source: &dyn TransportSource,
    pixels: &[u32],
) -> Result<Vec<f32>, CompressError> {
    let mut out = vec![0.0f32; pixels.len() * source.lights()];
    fetch_into(source, pixels, &mut out)?;
    Ok(out)
}

/// [`fetch_rows`] into `out` (`pixels.len() × l`, row-major), which the caller reuses.
pub(crate) fn fetch_into(
    source: &dyn TransportSource,
    pixels: &[u32],
    out: &mut [f32],
) -> Result<(), CompressError> {
    if pixels.is_empty() {
        return Ok(());
    }
    let l = source.lights();
    source
        .rows(pixels, out)
        .map_err(|e| CompressError::Source {
            pixel: pixels[0],
            source: e,
        })?;
    // A check without an early exit per element (which the compiler can vectorise), then the
    // position only where it failed.
    let finite = out
        .chunks(4096)
        .all(|c| !c.iter().fold(false, |bad, &x| bad | !x.is_finite()));
    if !finite && let Some(pos) = out.iter().position(|v| !v.is_finite()) {
        return Err(CompressError::NonFinite {
            pixel: pixels[pos / l],
            light: pos % l,
            value: out[pos],
        });
    }
    Ok(())
}

/// [`fetch_rows`], its time added to `counter` (thread-summed, as [`StageTimers`]).
pub(crate) fn fetch_timed(
    source: &dyn TransportSource,
    pixels: &[u32],
    counter: &AtomicU64,
) -> Result<Vec<f32>, CompressError> {
    let t0 = Instant::now();
    let rows = fetch_rows(source, pixels);
    StageTimers::add(counter, t0);
    rows
}

/// `Σ x²` in f64, in eight interleaved partial sums (one add chain per lane, which the compiler
/// vectorises; a single running sum waits on each add's latency), added in a fixed order.
pub(crate) fn sum_squares(x: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v as f64 * v as f64;
        }
    }
    let tail: f64 = chunks
        .remainder()
        .iter()
        .map(|&v| v as f64 * v as f64)
        .sum();
    acc.iter().sum::<f64>() + tail
}
