//! Where transport rows come from: the one interface between `bake` and `compress`.

/// Error raised by a [`TransportSource`] while producing rows.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// A `P × l` transport matrix that can be read row by row, for any set of pixels.
///
/// Pixels are numbered `y · width + x` (row 0 at the top). Rows of inactive pixels (those that
/// see the environment directly) are never requested for compression.
pub trait TransportSource: Sync {
    /// Image width in pixels.
    fn width(&self) -> usize;
    /// Image height in pixels.
    fn height(&self) -> usize;
    /// Number of lights `l` (cubemap texels).
    fn lights(&self) -> usize;
    /// Whether pixel `pixel` sees the scene, so that its row is compressed.
    fn active(&self, pixel: usize) -> bool;
    /// Writes the rows of `pixels` into `out` (row-major, `pixels.len() × lights()`), row `k`
    /// at `out[k·l .. (k+1)·l]`. Implementations may work in parallel.
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), SourceError>;
}

/// A dense in-memory transport matrix, for tests and for `--raw` checks.
#[derive(Clone, Debug)]
pub struct DenseSource {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Number of lights `l`.
    pub lights: usize,
    /// `P × l` row-major entries.
    pub t: Vec<f32>,
    /// Per-pixel activity; empty means every pixel is active.
    pub mask: Vec<bool>,
}

impl TransportSource for DenseSource {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn lights(&self) -> usize {
        self.lights
    }
    fn active(&self, pixel: usize) -> bool {
        self.mask.get(pixel).copied().unwrap_or(true)
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), SourceError> {
        let l = self.lights;
        for (k, &p) in pixels.iter().enumerate() {
            let p = p as usize;
            let row = self.t.get(p * l..(p + 1) * l).ok_or_else(|| {
                format!("pixel {p} outside the {}×{} image", self.width, self.height)
            })?;
            out[k * l..(k + 1) * l].copy_from_slice(row);
        }
        Ok(())
    }
}
