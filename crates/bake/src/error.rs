//! The one error type of the bake crate.

use std::path::PathBuf;

/// Everything that can stop a scene from loading or a bake from running.
#[derive(Debug, thiserror::Error)]
pub enum BakeError {
    /// The scene file does not exist or cannot be read.
    #[error("cannot read scene file {path}: {source}")]
    Io {
        /// The file that could not be read.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not a glTF 2.0 document the `gltf` crate accepts.
    #[error("{path} is not a valid glTF 2.0 file: {message}")]
    Gltf {
        /// The scene file.
        path: PathBuf,
        /// What the glTF parser reported.
        message: String,
    },
    /// A buffer the glTF document references is missing or too short.
    #[error("glTF buffer {index} of {path} cannot be loaded: {message}")]
    MissingBuffer {
        /// The scene file.
        path: PathBuf,
        /// Index of the buffer in the document.
        index: usize,
        /// Which file was looked for, or what else went wrong.
        message: String,
    },
    /// The scene has no usable triangles (no meshes, only points/lines, or all degenerate).
    #[error("the scene has no triangles to bake ({detail})")]
    NoTriangles {
        /// Why nothing was left (e.g. how many degenerate triangles were skipped).
        detail: String,
    },
    /// A vertex position (after the node transforms) is NaN or infinite.
    #[error("mesh {mesh:?} has a non-finite vertex position (vertex {vertex}): {value:?}")]
    NonFiniteVertex {
        /// Name or index of the mesh.
        mesh: String,
        /// Index of the offending vertex in its primitive.
        vertex: usize,
        /// The offending position.
        value: [f32; 3],
    },
    /// An index buffer refers past the end of its vertex buffer.
    #[error("mesh {mesh:?}: index {index} is out of range for {vertices} vertices")]
    BadIndex {
        /// Name or index of the mesh.
        mesh: String,
        /// The offending index.
        index: u32,
        /// How many vertices the primitive has.
        vertices: usize,
    },
    /// A setting is out of its valid range (zero image size, zero cube resolution, ...).
    #[error("invalid setting: {0}")]
    InvalidSetting(String),
    /// The requested image and cube sizes would need more memory than the machine has.
    #[error(
        "a {width}x{height} image with cube R={cube} needs about {needed_bytes} bytes \
         ({:.2} GiB) but only {available_bytes} bytes are available",
        *needed_bytes as f64 / (1u64 << 30) as f64
    )]
    TooLarge {
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
        /// Cubemap resolution R.
        cube: usize,
        /// The estimate of memory the bake needs.
        needed_bytes: u128,
        /// The memory budget the estimate was compared against.
        available_bytes: u128,
    },
    /// `rows` was called with a pixel index outside the image.
    #[error("pixel {pixel} is outside the {width}x{height} image")]
    PixelOutOfRange {
        /// The offending pixel index `i·W + j`.
        pixel: u32,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
    /// The output slice given to `rows` does not hold `pixels.len() · l` floats.
    #[error("output buffer holds {actual} floats, {expected} needed")]
    OutputSize {
        /// `pixels.len() · l`.
        expected: usize,
        /// `out.len()`.
        actual: usize,
    },
    /// A text value could not be parsed into a setting.
    #[error("cannot parse {value:?} as {what} (expected {expected})")]
    Parse {
        /// What was being parsed.
        what: &'static str,
        /// The text given.
        value: String,
        /// The accepted spellings.
        expected: &'static str,
    },
}
