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

/// What a bake's checkpoint must match before `relight bake --resume` reuses it: the binary's
/// version, the scene file's bytes, the bake settings, the G-buffer (which also catches changes
/// to a glTF's external buffers and textures that show in the image) and the effect plan.
pub(crate) fn fingerprint(
    scene: &str,
    settings: &bake::BakeSettings,
    baker: &bake::Baker,
) -> anyhow::Result<compress::Fingerprint> {
    let mut fp = compress::Fingerprint::new();
    fp.text("relight version", env!("CARGO_PKG_VERSION"));
    if scene == "default" {
        fp.text("scene", "the built-in default scene");
    } else {
        let bytes = std::fs::read(scene)
            .map_err(|e| anyhow::anyhow!("reading scene {scene} for its fingerprint: {e}"))?;
        fp.bytes("scene", &bytes);
    }
    fp.text("bake settings", format!("{settings:?}"));
    let g = baker.gbuffer();
    let floats = |v: &[[f32; 3]]| -> Vec<u8> {
        v.iter()
            .flat_map(|a| a.iter().flat_map(|x| x.to_le_bytes()))
            .collect()
    };
    fp.text("image", format!("{}×{}", g.width, g.height))
        .bytes("g-buffer albedo", &floats(&g.albedo))
        .bytes("g-buffer normal", &floats(&g.normal))
        .bytes("g-buffer mask", &g.mask)
        .bytes("effect plan", baker.plan().to_string().as_bytes());
    Ok(fp)
}
