//! Compression of light transport (DESIGN §5): a global light basis from sampled rows, then
//! blockwise adaptive PCA driven by the paper's d-metric, and the baselines it is compared with.
//!
//! `compress` is pure linear algebra: it knows nothing of scenes or GPUs.

pub mod model;
pub mod source;

pub use model::{Block, ErrorStats, Model};
pub use source::{DenseSource, SourceError, TransportSource};
