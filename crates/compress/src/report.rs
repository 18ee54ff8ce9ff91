//! What a compression reports: its stage times, flop counts and the quantities of the paper
//! it measured (serialised into `relight bake --json`).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use serde::Serialize;

/// Wall and thread-summed times of a compression, in seconds.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Seconds {
    /// Sampling rows and fitting `V_g` (wall, the last attempt).
    pub global_basis: f64,
    /// Where the global basis time went, summed over every attempt (sample growth, retries).
    pub global_basis_split: BasisSeconds,
    /// The §5.1 μ estimate (wall).
    pub mu_estimate: f64,
    /// The pass over all tiles (wall), including rows, projection and per-tile blocks.
    pub tiles: f64,
    /// Inside the source's `rows` (summed over threads: the bake when the source traces).
    pub rows: f64,
    /// `X = T V_g` (summed over threads).
    pub projection: f64,
    /// Block factorisations of the quadtree / fixed blocks (summed over threads).
    pub blocks: f64,
    /// CPCA clustering and cluster factorisation (wall).
    pub clustering: f64,
    /// Final truncation and assembly (wall).
    pub finalize: f64,
    /// Everything (wall).
    pub total: f64,
}

/// Counted floating-point operations (a multiply-add is two).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Flops {
    /// The global basis, summed over every attempt.
    pub global_basis: BasisFlops,
    /// `X = T V_g` and the exact global loss of every pass over the rows (summed over
    /// threads, as [`Seconds::projection`]): f32 products on the streamed methods' f32 route
    /// (tolerances from 0.01), whose exact leaf errors count with the blocks' time instead.
    pub projection: f64,
}

/// What a compression did and achieved; serialised into `relight bake --json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CompressReport {
    /// Method (`adaptive`, `global`, `blocks:B`, `cpca:K`, `cpca-adaptive`).
    pub method: String,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Lights `l`.
    pub lights: usize,
    /// Active pixels `P`.
    pub active_pixels: usize,
    /// Tolerance ε.
    pub tolerance: f64,
    /// Energy fraction the global basis was fitted to.
    pub energy: f64,
    /// Global basis count `N`.
    #[serde(rename = "N")]
    pub n_global: usize,
    /// Rows in the global-basis sample.
    pub sample_rows: usize,
    /// Whether the global loss was estimated on sample rows held out of the fit (the
    /// default energy), rather than in-sample.
    pub loss_estimated_on_held_out_rows: bool,
    /// `[rows, N]` for nested stratified sub-samples (¼, ½, all): N should be stable.
    pub n_by_sample: Vec<[usize; 2]>,
    /// Timings.
    pub seconds: Seconds,
    /// Floating-point operations of the global basis (every attempt) and of `X = T V_g` with
    /// its loss `Σ x G xᵀ` (`2 p l N + 2 p N²` per pass over `p` rows): with [`Seconds`], the
    /// achieved rates.
    pub flops: Flops,
    /// The §5.1 parameter estimate (μ, p*, predicted clusters).
    pub estimate: MuEstimate,
    /// Mean μ over the splits the quadtree / binary CPCA evaluated.
    pub mu_measured: Option<f64>,
    /// Splits evaluated.
    pub splits_tried: usize,
    /// Splits taken (`d > 0`).
    pub splits_taken: usize,
    /// Blocks (clusters) in the model.
    pub blocks: usize,
    /// Mean `n_i` over blocks.
    pub mean_n: f64,
    /// Largest `n_i`.
    pub max_n: usize,
    /// `Σ n_i N`: the global-to-local term of the cost.
    pub cost_global_term: u64,
    /// `Σ n_i p_i`: the local-to-pixel term of the cost.
    pub cost_pixel_term: u64,
    /// `Σ n_i (N + p_i)`.
    pub cost_total: u64,
    /// `cost_total / P`.
    pub cost_per_pixel: f64,
    /// `N`: what global PCA costs per pixel, for comparison.
    pub global_pca_cost_per_pixel: f64,
    /// `‖T‖_F`.
    pub norm_t: f64,
    /// `‖T (I − V_g V_gᵀ)‖_F`.
    pub global_loss: f64,
    /// Block truncation loss `(Σ_i Σ_{k ≥ n_i} σ_ik²)^½`.
    pub block_loss: f64,
    /// Achieved `‖T − T̃‖_F / ‖T‖_F` (exact, up to the f32 rounding of the stored factors).
    pub rel_error: f64,
    /// The sample's estimate of `‖T‖_F`.
    pub norm_t_estimate: f64,
    /// The sample's estimate of the global loss.
    pub global_loss_estimate: f64,
    /// The image error under the probe lights (`image-adaptive` only).
    pub image_error: Option<crate::model::ImageAccuracy>,
    /// Whether the streamed pass had to be repeated with the exact budget.
    pub second_pass: bool,
    /// Times the compression was repeated with a 2× larger sample because the global basis
    /// left too little of the budget, or grown (see [`crate::FIRST_GROWTH`]) because the last
    /// growth moved N by more than [`crate::N_STABLE`] (default energy only).
    pub sample_retries: usize,
}

/// Wall seconds inside the global basis, summed over the calls of one compression.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BasisSeconds {
    /// Fetching the sampled rows from the source (the bake of the sample).
    pub rows: f64,
    /// Adding the rows to the light Gram matrix.
    pub gram: f64,
    /// Subspace iterations and Rayleigh–Ritz steps.
    pub eigen: f64,
    /// Projecting the held-out rows and choosing N.
    pub choose: f64,
}

/// Floating-point operations counted inside the global basis (a multiply-add is two), summed
/// over the calls of one compression: with [`BasisSeconds`], the achieved rate.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BasisFlops {
    /// Adding rows to the light Gram matrix (`l²` per row: its lower triangle).
    pub gram: f64,
    /// Subspace iterations and Rayleigh–Ritz steps: the operator products, the QR
    /// factorisations and the small projections.
    pub eigen: f64,
}

/// The §5.1 estimate, as reported.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MuEstimate {
    /// Patch centres used (pixel indices).
    pub centres: Vec<u32>,
    /// `(p, n)` for each centre and patch side.
    pub points: Vec<Vec<(usize, usize)>>,
    /// Mean over the centres of the fitted log–log slope, weighted by each centre's largest
    /// dimensionality.
    pub slope: Option<f64>,
    /// `μ = 4^(−s)` (quadtree, r = 4).
    pub mu: Option<f64>,
    /// `μ = 2^(−s)` (binary CPCA, r = 2).
    pub mu_binary: Option<f64>,
    /// `p*` for r = 4.
    pub p_star: Option<f64>,
    /// `p*` for r = 2.
    pub p_star_binary: Option<f64>,
    /// Predicted CPCA cluster count `P / p*` (r = 2).
    pub predicted_clusters: Option<usize>,
    /// The minimum of the constant-μ cost model, [`crate::mu::p_opt`]: the predicted best fixed block
    /// area.
    pub p_opt: Option<f64>,
}

/// Thread-summed stage timers (nanoseconds).
#[derive(Default)]
pub(crate) struct StageTimers {
    pub rows: AtomicU64,
    pub projection: AtomicU64,
    pub blocks: AtomicU64,
    /// Flops of the projections (not a time).
    pub projection_flops: AtomicU64,
}

impl StageTimers {
    /// Adds the time since `since` to `counter`.
    pub(crate) fn add(counter: &AtomicU64, since: Instant) {
        counter.fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }

    /// `counter` in seconds.
    pub(crate) fn secs(counter: &AtomicU64) -> f64 {
        counter.load(Ordering::Relaxed) as f64 * 1e-9
    }
}
