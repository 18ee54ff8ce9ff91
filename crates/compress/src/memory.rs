//! An upper estimate of the heap a compression needs, before any work starts, so that a
//! caller can refuse sizes that cannot fit.

use crate::basis::{BATCH, LIGHT_GRAM_MAX, ROW_CACHE_MAX_BYTES};
use crate::project::{CHUNK, F32_PROJECTION_MIN_TOLERANCE};
use crate::stability::STABLE_SAMPLE_MAX;
use crate::{CompressSettings, Method};

/// Rows per source call while sampling and per projection chunk.
const SAMPLE_BATCH: f64 = BATCH as f64;
const PROJECT_CHUNK: f64 = CHUNK as f64;
/// Matrix-product packing buffers and factorisation workspaces a worker touches, as
/// `tests/memory.rs` measures them against the resident peak.
const WORKSPACE: f64 = 3e6;

/// Peak heap bytes of [`crate::compress`] for an image of `width × height` pixels (all of
/// them taken as active) and `lights` lights with `settings`, not counting the source.
///
/// The global basis count is not known before the sample is fitted, so the estimate takes its
/// largest possible value `N = min(l, s)`, and leaves that keep every vector they may. `s` is
/// the largest sample the basis reaches: with the default energy the sample doubles until N
/// is stable, up to [`crate::STABLE_SAMPLE_MAX`] rows (doublings for the budget, which the
/// report counts in `sample_retries` with the others, may rarely go further), the asked one
/// otherwise. What it counts, in f64 unless said:
///
/// - the global-basis cache, alive to the end: the light Gram matrix `l²` (or the fitted rows
///   `⅘ s l` when `l >` [`LIGHT_GRAM_MAX`]), every sampled row as f32 (`s l`, 4 bytes; they
///   are served to the pass over the tiles instead of being traced again) up to
///   [`crate::ROW_CACHE_MAX_BYTES`] and the held-out fifth past it, with a 32-byte
///   index entry each, and the last Ritz basis `l N`; while fitting, five `l × N` blocks of
///   the subspace iteration, or one batch of rows and its `l × l` Gram while it is added;
/// - the adaptive and fixed-block pass, per busy worker thread: one chunk of rows (f32 and
///   f64), a tile's projected rows with the quadtree's copies and factors, `10 t² N` for tiles
///   of `t × t` pixels (`3 t² N` for fixed blocks), the tile's fetched rows `t² l` as f32 where
///   its projection runs in f32 (tolerances from 0.01), and 3 MB of product and factorisation
///   workspace; and the leaves of
///   every tile, at most `2 P N` f32;
/// - global PCA and CPCA: every projected row twice while they are gathered, then the
///   clustering's or the factorisation's copies and factors, `12 P N` in all (as `tests/memory.rs` measures it);
/// - the μ estimate's patch rows that the sample did not hold (`l` f32 each, at most
///   `mu_centres` patches of `min(tile, 32)²` pixels), kept until the pass reads them;
/// - the model (`l N + 2 P N` f32 at most), written once the leaves are freed.
pub fn memory_estimate(
    settings: &CompressSettings,
    width: usize,
    height: usize,
    lights: usize,
) -> u64 {
    let s = largest_sample(settings, width * height) as usize;
    memory_estimate_for(settings, width, height, lights, lights.min(s))
}

/// The largest sample the global basis fits: with the default energy the sample doubles
/// until N is stable, up to [`crate::STABLE_SAMPLE_MAX`] rows; with a given energy it is the
/// asked one; never more than every pixel.
fn largest_sample(settings: &CompressSettings, pixels: usize) -> f64 {
    let s = if settings.energy.is_none() && settings.n_stable.is_finite() {
        settings.sample_rows.max(STABLE_SAMPLE_MAX)
    } else {
        settings.sample_rows
    };
    (s as f64).min(pixels as f64)
}

/// [`memory_estimate`] for a known global basis count `n_global` (for instance the `N` of an
/// earlier compression of the same scene) instead of its largest possible value.
pub fn memory_estimate_for(
    settings: &CompressSettings,
    width: usize,
    height: usize,
    lights: usize,
    n_global: usize,
) -> u64 {
    let p = (width * height) as f64;
    let l = lights as f64;
    let threads = rayon::current_num_threads() as f64;
    let s = largest_sample(settings, width * height);
    let n = (n_global as f64).clamp(1.0, l.max(1.0));
    let fit = if lights <= LIGHT_GRAM_MAX {
        l * l
    } else {
        0.8 * s * l
    };
    let kept = (4.0 * s * l).min(ROW_CACHE_MAX_BYTES as f64 + 0.8 * s * l);
    let cache = 8.0 * (fit + l * n) + kept + 32.0 * s + 16.0 * p;
    // One batch of rows (f32 as fetched, f64 for the product) and, on the Gram route, its batch Gram before it is scattered into the cache's.
    let batch_gram = if lights <= LIGHT_GRAM_MAX { l * l } else { 0.0 };
    let fitting = 8.0 * (5.0 * l * n + 2.0 * n * n + batch_gram) + 14.0 * SAMPLE_BATCH * l;
    let basis = 8.0 * (l * n + n * n);
    let t = settings.tile.max(1);
    let tile = (t as f64).powi(2).min(p);
    let tiles = (width.div_ceil(t) * height.div_ceil(t)) as f64;
    let workers = threads.min(tiles).max(1.0);
    let pass = match settings.method {
        Method::Adaptive | Method::Blocks(_) => {
            // The quadtree holds up to ten copies of a tile's rows; fixed blocks three (the
            // projected rows, one block's copy and its factors).
            let copies = if matches!(settings.method, Method::Adaptive) {
                10.0
            } else {
                3.0
            };
            let kept_rows = if settings.tolerance >= F32_PROJECTION_MIN_TOLERANCE {
                4.0 * tile * l
            } else {
                0.0
            };
            let per_worker =
                12.0 * PROJECT_CHUNK * l + 8.0 * copies * tile * n + kept_rows + WORKSPACE;
            workers * per_worker + 4.0 * 2.0 * p * n
        }
        // A group's rows in f32 and f64, and the blocks' `W_i` over the lit lights, budgeted at
        // half the dense `T` in f32. The default scene's model holds 0.32 of it at ε = 0.05,
        // Suzanne's 0.71: such a bake can pass this estimate and is then held to the limit.
        Method::ImageAdaptive => 12.0 * tile * l + 2.0 * p * l,
        Method::Global | Method::Cpca(_) | Method::CpcaAdaptive => {
            8.0 * 12.0 * p * n + threads * WORKSPACE
        }
    };
    let model = 4.0 * (l * n + 2.0 * p * n) + 8.0 * p;
    // The μ estimate's unsampled patch rows, kept (f32) until the pass has read them.
    let side = settings.tile.clamp(2, 32) as f64;
    let stash = 4.0 * l * (settings.mu_centres as f64 * side * side).min(p);
    let peak = cache + basis + fitting.max(pass + stash + model);
    peak.ceil() as u64
}
