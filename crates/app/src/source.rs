//! The baker as a [`compress::TransportSource`]: compress pulls rows tile by tile and never holds
//! the whole matrix.

use compress::{SourceError, TransportSource};

/// Rows straight from the ray tracer.
pub(crate) struct BakeSource<'a> {
    pub(crate) baker: &'a bake::Baker,
}

impl TransportSource for BakeSource<'_> {
    fn width(&self) -> usize {
        self.baker.gbuffer().width as usize
    }
    fn height(&self) -> usize {
        self.baker.gbuffer().height as usize
    }
    fn lights(&self) -> usize {
        self.baker.cubemap().lights()
    }
    fn active(&self, pixel: usize) -> bool {
        self.baker.gbuffer().mask[pixel] != 0
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), SourceError> {
        Ok(self.baker.rows(pixels, out)?)
    }
}
