//! What the app's custom-main benches share: the default scene's uncompressed T, and
//! comma-separated list flags.

use std::str::FromStr;
use std::time::Instant;

/// The default scene's whole T at `settings`, the baker (its cubemap and G-buffer) and the
/// tracing time in seconds.
pub(crate) fn trace(
    settings: &bake::BakeSettings,
) -> anyhow::Result<(compress::DenseSource, bake::Baker, f64)> {
    let t = Instant::now();
    let baker = bake::Baker::new(&bake::default_scene(), settings)?;
    let pixels = (settings.width * settings.height) as usize;
    let lights = baker.cubemap().lights();
    let mut rows = vec![0f32; pixels * lights];
    let all: Vec<u32> = (0..pixels as u32).collect();
    for (chunk, out) in all.chunks(1024).zip(rows.chunks_mut(1024 * lights)) {
        baker.rows(chunk, out)?;
    }
    let dense = compress::DenseSource {
        width: settings.width as usize,
        height: settings.height as usize,
        lights,
        t: rows,
        mask: baker.gbuffer().mask.iter().map(|&m| m != 0).collect(),
    };
    Ok((dense, baker, t.elapsed().as_secs_f64()))
}

/// The values after `flag` in `args` as a comma-separated list, or `None` without the flag.
pub(crate) fn list<T: FromStr>(
    args: &[String],
    flag: &str,
    example: &str,
) -> anyhow::Result<Option<Vec<T>>>
where
    T::Err: std::error::Error + Send + Sync + 'static,
{
    let Some(i) = args.iter().position(|a| a == flag) else {
        return Ok(None);
    };
    let v = args
        .get(i + 1)
        .ok_or_else(|| anyhow::anyhow!("{flag} needs a list, e.g. {example}"))?;
    Ok(Some(
        v.split(',').map(str::parse).collect::<Result<_, _>>()?,
    ))
}
