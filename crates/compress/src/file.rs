//! The `.relight` model file (DESIGN §6).

/// Errors reading or writing a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// I/O failure.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}
