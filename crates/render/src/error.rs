//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong while loading light, building GPU resources or rendering.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No adapter matched (none at all, or none matching `WGPU_ADAPTER_NAME`).
    #[error("no GPU adapter found{0}")]
    NoAdapter(String),
    /// The adapter refused to create a device.
    #[error("could not create a device on {adapter}: {reason}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// wgpu's reason.
        reason: String,
    },
    /// wgpu reported a validation or out-of-memory error.
    #[error("GPU error during {during}: {reason}")]
    Gpu {
        /// What was being done.
        during: &'static str,
        /// wgpu's message.
        reason: String,
    },
    /// The device could not allocate a buffer or texture (wgpu's out-of-memory error).
    #[error("out of GPU memory during {during}: {reason}")]
    OutOfMemory {
        /// What was being done.
        during: &'static str,
        /// wgpu's message.
        reason: String,
    },
    /// The device was lost (destroyed, driver reset, GPU removed) or a wait on it failed or
    /// timed out.
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    /// A buffer the model needs does not fit the adapter's limits (never silently clamped).
    #[error("{what} needs {bytes} bytes, more than the adapter allows ({limit} bytes)")]
    TooLarge {
        /// Which resource.
        what: String,
        /// Bytes needed.
        bytes: u64,
        /// The adapter's limit.
        limit: u64,
    },
    /// The model is internally inconsistent (lengths, offsets, indices, non-finite values).
    #[error("invalid model: {0}")]
    BadModel(String),
    /// An environment map could not be used (NaN, infinities, negative values, shape).
    #[error("bad environment map {path}: {reason}")]
    BadEnvironment {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Reading or decoding an image file failed.
    #[error("cannot read {path}: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// Writing an output file failed.
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The encoder's or file system's message.
        reason: String,
    },
    /// A parameter is out of range or a value cannot be parsed.
    #[error("invalid parameter: {0}")]
    BadParameter(String),
}
