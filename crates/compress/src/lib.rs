//! Compression of light transport (docs/design.md §5): a global light basis from sampled rows,
//! then blockwise adaptive PCA driven by the paper's d-metric, and the baselines it is compared
//! with.
//!
//! Implements Mahajan, Kemelmacher-Shlizerman, Ramamoorthi and Belhumeur, "A Theory of Locally
//! Low Dimensional Light Transport" (SIGGRAPH 2007), §4–5: the cost model `c = n (p + N)`
//! (eq. 19), the subdivision metric `d = (1 − μ) n p + (1 − r μ) n N` (eq. 23) and the optimal
//! patch size `p* = N (rμ − 1)/(1 − μ)` (eq. 27); with the baselines of Nayar et al. 2004 (fixed
//! blocks) and Sloan et al. 2003 (clustered PCA).
//!
//! `compress` is pure linear algebra: it knows nothing of scenes or GPUs. Its stages
//! ([`compress`], module `pipeline`): a stratified random sample of rows gives the global basis
//! `V_g` (`basis`); a few patches estimate μ and p* (`mu`); every tile of rows is fetched from
//! the [`TransportSource`], projected (`X = T V_g`, `project`) and factored by the chosen
//! [`Method`] (`tree`, `fixed`, `cpca`); a final truncation (`budget`) makes
//! `‖T − T̃‖_F ≤ ε ‖T‖_F` exact.
//!
//! Model contents: per block, `U_i` (`p_i × n_i`, orthonormal columns), `W_i = U_iᵀ X_i =
//! S_i V_iᵀ` (`n_i × N`) and exactly `n_i` singular values (descending), so the renderer can
//! truncate a block to its first `k ≤ n_i` vectors at run time.

pub mod accuracy;
pub mod analysis;
pub mod atomic;
mod basis;
mod budget;
pub mod checkpoint;
mod cpca;
mod dense;
pub mod factor;
mod fetch;
pub mod file;
mod fixed;
mod global_loss;
mod image;
mod leaf;
mod memory;
pub mod metric;
pub mod model;
pub mod mu;
mod pass;
mod pipeline;
pub mod probe_reference;
mod project;
mod qr;
mod report;
mod row_cache;
mod runs;
pub mod settings;
pub mod source;
mod stability;
#[cfg(test)]
mod test_matrices;
mod tile;
mod tree;

pub use atomic::AtomicWriteError;
pub use basis::{LIGHT_GRAM_MAX, ROW_CACHE_MAX_BYTES};
pub use checkpoint::{Checkpoint, CheckpointError, CheckpointStats, Fingerprint};
pub use dense::FAER_TASKS;
pub use file::ModelError;
pub use image::{ROOT, compress_image};
pub use memory::{memory_estimate, memory_estimate_for};
pub use model::{Block, ErrorStats, Model};
pub use pipeline::{compress, compress_with_checkpoint};
pub use report::{BasisFlops, BasisSeconds, CompressReport, Flops, MuEstimate, Seconds};
pub use settings::{CompressSettings, Method, Progress};
pub use source::{DenseSource, SourceError, TransportSource};
pub use stability::{FIRST_GROWTH, N_STABLE, STABLE_SAMPLE_MAX};

/// Errors of [`compress`] (model file errors are [`ModelError`]).
#[derive(Debug, thiserror::Error)]
pub enum CompressError {
    /// The settings are out of range or name an unknown method.
    #[error("invalid compression settings: {0}")]
    Settings(String),
    /// The transport source failed to produce rows.
    #[error("transport source failed on a request starting at pixel {pixel}: {source}")]
    Source {
        /// First pixel of the failed request.
        pixel: u32,
        /// The source's error.
        #[source]
        source: SourceError,
    },
    /// A transport entry is NaN or infinite.
    #[error("transport entry at pixel {pixel}, light {light} is {value}: not finite")]
    NonFinite {
        /// Pixel index `y · width + x`.
        pixel: u32,
        /// Light (cubemap texel) index.
        light: usize,
        /// The offending value.
        value: f32,
    },
    /// No pixel sees the scene, so there is nothing to compress.
    #[error("no active pixel: every pixel sees the environment directly")]
    NoActivePixels,
    /// The global basis alone loses more than the tolerance: nothing is left for the blocks.
    #[error(
        "the global basis loses {global_rel:.4e} of ‖T‖ (relative), more than the tolerance \
         {tolerance}: no error budget is left for the blocks (raise `energy`, the sample size or \
         the tolerance)"
    )]
    NoBlockBudget {
        /// `‖T (I − V_g V_gᵀ)‖_F / ‖T‖_F`.
        global_rel: f64,
        /// The tolerance ε asked for.
        tolerance: f64,
    },
    /// A factorisation did not converge.
    #[error("{what} did not converge")]
    Factorization {
        /// Which factorisation.
        what: &'static str,
    },
}
