//! The pixel-scale floors of the image error, from a stratified sample of rows: before any
//! tile is factored, every tile needs `φ · mean b_k` for every probe `k`.

use crate::accuracy::{FLOOR, ProbeSet};
use crate::{CompressError, TransportSource};

/// Rows in the sample. The floor is a weight, not a bound: a mean known to a few per cent
/// (the standard error of a 1024-pixel stratified mean) moves it by as much, and tracing more
/// rows would add to every bake.
pub(super) const FLOOR_SAMPLE: usize = 1024;

/// What the sample gives.
pub(super) struct Sampled {
    /// Per probe, `φ` times the sampled mean of `b_k = T L_k` over surface pixels (at least
    /// the smallest positive f64, so that a black image still has a scale).
    pub floors: Vec<f64>,
    /// Lights with a non-zero entry in some sampled row: the estimate of `N` in the cost.
    pub lit: usize,
}

/// Samples every `P / FLOOR_SAMPLE`-th active pixel in scanline order (a stratified sample).
pub(super) fn sample(
    source: &dyn TransportSource,
    active: &[u32],
    probes: &ProbeSet,
) -> Result<Sampled, CompressError> {
    let stride = active.len().div_ceil(FLOOR_SAMPLE).max(1);
    let pixels: Vec<u32> = active.iter().step_by(stride).copied().collect();
    let l = source.lights();
    let mut rows = vec![0.0f32; pixels.len() * l];
    super::fetch(source, &pixels, &mut rows)?;
    let k = probes.len();
    let mut sums = vec![0.0f64; k];
    let mut seen = vec![false; l];
    for row in rows.chunks_exact(l) {
        for (j, &t) in row.iter().enumerate() {
            if t != 0.0 {
                seen[j] = true;
            }
        }
        for (q, s) in sums.iter_mut().enumerate() {
            let light = probes.probe(q);
            *s += row
                .iter()
                .zip(light)
                .map(|(&t, &r)| t as f64 * r as f64)
                .sum::<f64>();
        }
    }
    let count = pixels.len().max(1) as f64;
    Ok(Sampled {
        floors: sums
            .iter()
            .map(|s| (FLOOR * s / count).max(f64::MIN_POSITIVE))
            .collect(),
        lit: seen.iter().filter(|&&s| s).count(),
    })
}
