//! The bake → compress pipeline shared by `relight bake` and the desktop app.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

/// Compresses `source` (rows from `baker`, or a dense copy of them), saving finished work in
/// `checkpoint` when given, and reporting progress with a terminal progress bar per stage that
/// shows rays per second and an ETA.
pub(crate) fn compress_with_progress(
    source: &dyn compress::TransportSource,
    baker: &bake::Baker,
    cs: &compress::CompressSettings,
    checkpoint: Option<&compress::Checkpoint>,
    quiet: bool,
) -> anyhow::Result<(compress::Model, compress::CompressReport)> {
    let bar = Mutex::new(None::<(ProgressBar, &'static str)>);
    let rays_at_start = baker.rays_traced();
    let t0 = Instant::now();
    let progress = |p: compress::Progress| {
        if quiet {
            return;
        }
        let mut guard = bar.lock().unwrap_or_else(|e| e.into_inner());
        if guard.as_ref().is_none_or(|(_, stage)| *stage != p.stage) {
            if let Some((old, _)) = guard.take() {
                old.finish();
            }
            guard.replace((progress_bar(false, p.stage, p.total as u64), p.stage));
        }
        if let Some((b, _)) = guard.as_ref() {
            b.set_length(p.total as u64);
            b.set_position(p.done as u64);
            let secs = t0.elapsed().as_secs_f64().max(1e-9);
            let rays = baker.rays_traced() - rays_at_start;
            b.set_message(format!("{:.1} Mrays/s", rays as f64 / secs / 1e6));
        }
    };
    let result = compress_by_method(source, baker.cubemap(), cs, &progress, checkpoint);
    if let Some((b, _)) = bar.lock().unwrap_or_else(|e| e.into_inner()).take() {
        b.finish();
    }
    result
}

/// The probe set every `image-adaptive` bake is held to: stratified suns, the built-in sky at
/// several sun positions and the bundled env maps turned about the vertical.
pub(crate) fn default_probes(cube: &bake::Cubemap) -> anyhow::Result<compress::accuracy::ProbeSet> {
    render::probes::probe_set(
        cube,
        render::probes::ProbeKinds::ALL,
        render::probes::DEFAULT_SEED,
    )
    .context("building the probe lights")
}

/// Compresses by `cs.method`: `image-adaptive` against [`default_probes`] (it keeps no
/// checkpoint), any other method through the checkpointed pipeline.
pub(crate) fn compress_by_method(
    source: &dyn compress::TransportSource,
    cube: &bake::Cubemap,
    cs: &compress::CompressSettings,
    progress: &(dyn Fn(compress::Progress) + Sync),
    checkpoint: Option<&compress::Checkpoint>,
) -> anyhow::Result<(compress::Model, compress::CompressReport)> {
    if cs.method == compress::Method::ImageAdaptive {
        let probes = default_probes(cube)?;
        return Ok(compress::compress_image(source, cs, &probes, progress)?);
    }
    Ok(compress::compress_with_checkpoint(
        source, cs, progress, checkpoint,
    )?)
}

/// A terminal progress bar for one stage (hidden when `quiet`).
pub(crate) fn progress_bar(quiet: bool, stage: &str, total: u64) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>14} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(stage.to_string());
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}
