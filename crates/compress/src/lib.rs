//! Compression of light transport (DESIGN §5): a global light basis from sampled rows, then
//! blockwise adaptive PCA driven by the paper's d-metric, and the baselines it is compared with.
//!
//! Implements Mahajan, Kemelmacher-Shlizerman, Ramamoorthi and Belhumeur, "A Theory of Locally
//! Low Dimensional Light Transport" (SIGGRAPH 2007), §4–5: the cost model `c = n (p + N)`
//! (eq. 19), the subdivision metric `d = (1 − μ) n p + (1 − r μ) n N` (eq. 23) and the optimal
//! patch size `p* = N (rμ − 1)/(1 − μ)` (eq. 27); with the baselines of Nayar et al. 2004 (fixed
//! blocks) and Sloan et al. 2003 (clustered PCA).
//!
//! `compress` is pure linear algebra: it knows nothing of scenes or GPUs.
//!
//! Pipeline ([`compress`]): a stratified random sample of rows gives the global basis `V_g`
//! (energy `1 − ε²/2` of the fitted rows, the loss estimated on held-out rows;
//! [`CompressSettings::energy`] overrides; see `basis.rs` for the sample cache, the incremental
//! Gram and the randomized eigensolver); every tile of rows is fetched
//! from the [`TransportSource`], projected (`X = T V_g`) and factored by the chosen
//! [`Method`]; a final truncation makes `‖T − T̃‖_F ≤ ε ‖T‖_F` exact (see `leaf.rs`: each leaf
//! keeps spare vectors and exact tail energies, so the budget, which needs `‖T‖_F` and the
//! global loss over every row, is applied after the pass; if the spares do not suffice the
//! pass is repeated once with the exact budget).
//!
//! Model contents: per block, `U_i` (`p_i × n_i`, orthonormal columns), `W_i = U_iᵀ X_i =
//! S_i V_iᵀ` (`n_i × N`) and exactly `n_i` singular values (descending), so the renderer can
//! truncate a block to its first `k ≤ n_i` vectors at run time.

pub mod accuracy;
pub mod analysis;
pub mod atomic;
mod basis;
mod bf16;
pub mod checkpoint;
mod cpca;
pub mod file;
mod image;
mod leaf;
pub mod linalg;
mod memory;
pub mod model;
pub mod params;
mod pipeline;
mod rows;
pub mod settings;
pub mod source;
pub mod tree;

pub use atomic::AtomicWriteError;
pub use basis::{BasisFlops, BasisSeconds, LIGHT_GRAM_MAX, ROW_CACHE_MAX_BYTES};
pub use checkpoint::{Checkpoint, CheckpointError, CheckpointStats, Fingerprint};
pub use file::ModelError;
pub use image::{ROOT, compress_image};
pub use memory::{memory_estimate, memory_estimate_for};
pub use model::{Block, ErrorStats, Model};
pub use pipeline::{
    CompressReport, FIRST_GROWTH, Flops, N_STABLE, STABLE_SAMPLE_MAX, Seconds, compress,
    compress_with_checkpoint,
};
pub use settings::{CompressSettings, Method, Progress};
pub use source::{DenseSource, SourceError, TransportSource};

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
