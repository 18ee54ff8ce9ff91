//! `relight bake`: scene → effect plan → transport rows → compressed model.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use compress::{Checkpoint, CompressSettings, Fingerprint};
use serde_json::json;

use crate::cli::{BakeArgs, parse_res};
use crate::pipeline::progress_bar;
use crate::source::BakeSource;

/// Largest uncompressed T that `--raw` writes (it is held in memory once).
const RAW_LIMIT_BYTES: usize = 2 << 30;

pub(crate) fn settings(args: &BakeArgs) -> anyhow::Result<bake::BakeSettings> {
    let (width, height) = parse_res(&args.res)?;
    let v = |a: Option<[f32; 3]>| a.map(glam::Vec3::from_array);
    Ok(bake::BakeSettings {
        width,
        height,
        cube: args.cube,
        texel_samples: args.texel_samples,
        camera_samples: args.camera_samples,
        shadows: args.shadows.parse().map_err(anyhow::Error::msg)?,
        glossy: args.glossy.parse().map_err(anyhow::Error::msg)?,
        bounces: args.bounces.parse().map_err(anyhow::Error::msg)?,
        camera: bake::CameraOverride {
            eye: v(args.eye),
            target: v(args.target),
            up: v(args.up),
            fov_deg: args.fov,
        },
    })
}

pub(crate) fn run(args: &BakeArgs) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let settings = settings(args)?;
    let method: compress::Method = args.method.parse().map_err(anyhow::Error::msg)?;
    let scene = if args.scene == "default" {
        bake::default_scene()
    } else {
        bake::load_scene(std::path::Path::new(&args.scene))
            .with_context(|| format!("loading scene {}", args.scene))?
    };
    let cs = compress::CompressSettings {
        tolerance: args.tolerance,
        energy: args.energy,
        method,
        seed: args.seed,
        tile: args.tile,
        sample_rows: args.sample_rows,
        n_stable: args.n_stable,
        ..Default::default()
    };
    check_memory(&settings, &cs, scene.triangle_count(), args.quiet)?;
    let baker = bake::Baker::new(&scene, &settings).context("preparing the bake")?;
    let t_setup = t_start.elapsed().as_secs_f64();
    if !args.quiet {
        eprintln!("{}", baker.plan());
    }

    let g = baker.gbuffer();
    let (pixels, lights) = (
        g.width as usize * g.height as usize,
        baker.cubemap().lights(),
    );
    // `--raw`: trace T once into memory, write it, and compress exactly those rows.
    let dense = match &args.raw {
        Some(path) => {
            let bytes = pixels.saturating_mul(lights).saturating_mul(4);
            if bytes > RAW_LIMIT_BYTES {
                bail!(
                    "--raw would hold the uncompressed T of {pixels} pixels × {lights} lights = {:.1} GiB; \
                     it is meant for small images (limit {} GiB)",
                    bytes as f64 / (1u64 << 30) as f64,
                    RAW_LIMIT_BYTES >> 30
                );
            }
            let mut t = vec![0f32; pixels * lights];
            let all: Vec<u32> = (0..pixels as u32).collect();
            let bar = progress_bar(args.quiet, "tracing T", pixels as u64);
            for (chunk, out) in all.chunks(4096).zip(t.chunks_mut(4096 * lights)) {
                baker.rows(chunk, out)?;
                bar.inc(chunk.len() as u64);
            }
            bar.finish_and_clear();
            crate::npy::write_f32_rows(path, pixels, lights, 4096, |first, out| {
                out.copy_from_slice(&t[first * lights..first * lights + out.len()]);
                Ok(())
            })?;
            Some(compress::DenseSource {
                width: g.width as usize,
                height: g.height as usize,
                lights,
                t,
                mask: g.mask.iter().map(|&m| m != 0).collect(),
            })
        }
        None => None,
    };

    let mut checkpoint = None;
    let (mut model, report) = match &dense {
        Some(d) => crate::pipeline::compress_with_progress(d, &baker, &cs, None, args.quiet)?,
        None => {
            let source = BakeSource { baker: &baker };
            if !args.no_checkpoint {
                let fp = crate::source::fingerprint(&args.scene, &settings, &baker)?;
                checkpoint = Some(open_checkpoint(args, &source, &cs, &fp)?);
            }
            crate::pipeline::compress_with_progress(
                &source,
                &baker,
                &cs,
                checkpoint.as_ref(),
                args.quiet,
            )?
        }
    };
    let t_bake_compress = t_start.elapsed().as_secs_f64() - t_setup;

    model.albedo = g.albedo.clone();
    model.normal = g.normal.clone();
    let effects = baker.effect_report();
    let rays = baker.rays_traced();
    let meta = json!({
        "scene": args.scene,
        "settings": {
            "width": settings.width, "height": settings.height, "cube": settings.cube,
            "texel_samples": settings.texel_samples, "camera_samples": settings.camera_samples,
            "shadows": args.shadows, "glossy": args.glossy, "bounces": args.bounces,
            "seed": args.seed,
        },
        "plan": baker.plan(),
        "effects": effects,
        "report": report,
        "rays": rays,
        "seconds": { "setup": t_setup, "bake_and_compress": t_bake_compress },
        "checkpoint": checkpoint.as_ref().map(checkpoint_json),
    });
    model.meta_json = meta.to_string();
    model
        .write(&args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    if let Some(ck) = checkpoint {
        finish_checkpoint(ck, args.quiet);
    }

    let summary = crate::info_cmd::summary(&model, Some(t_start.elapsed().as_secs_f64()));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !args.quiet {
        eprintln!("{}", crate::info_cmd::describe(&model));
        eprintln!(
            "wrote {} in {:.1} s ({} rays)",
            args.output.display(),
            t_start.elapsed().as_secs_f64(),
            rays
        );
    }
    Ok(())
}

/// Where a bake to `output` saves its finished work: `OUTPUT.partial/` beside it.
pub(crate) fn partial_dir(output: &Path) -> PathBuf {
    let mut name = output
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "scene.relight".into());
    name.push(".partial");
    output.with_file_name(name)
}

fn open_checkpoint(
    args: &BakeArgs,
    source: &BakeSource<'_>,
    cs: &CompressSettings,
    fp: &Fingerprint,
) -> anyhow::Result<Checkpoint> {
    let dir = partial_dir(&args.output);
    let ck = Checkpoint::open(&dir, source, cs, fp, args.resume).with_context(|| {
        if args.resume {
            format!("resuming the bake saved in {}", dir.display())
        } else {
            format!("preparing {} for the bake's finished work", dir.display())
        }
    })?;
    if !args.quiet {
        if args.resume && ck.resumed() {
            eprintln!("resuming from the work saved in {}", dir.display());
        } else if args.resume {
            eprintln!(
                "nothing to resume in {}: baking from the start",
                dir.display()
            );
        } else if ck.discarded_previous() {
            eprintln!(
                "deleted the unfinished bake in {} (pass --resume to continue one)",
                dir.display()
            );
        }
        if !ck.resumed() {
            eprintln!(
                "saving finished work in {} (if interrupted, run the same command with --resume)",
                dir.display()
            );
        }
    }
    Ok(ck)
}

fn checkpoint_json(ck: &Checkpoint) -> serde_json::Value {
    let s = ck.stats();
    json!({
        "resumed": ck.resumed(),
        "basis_reused": s.basis_reused,
        "mu_reused": s.mu_reused,
        "tiles_reused": s.tiles_reused,
        "written": s.written,
        "damaged": s.damaged.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "write_error": s.write_error,
    })
}

/// Reports what the checkpoint did and deletes it (the model is written).
fn finish_checkpoint(ck: Checkpoint, quiet: bool) {
    let s = ck.stats();
    for p in &s.damaged {
        eprintln!(
            "warning: damaged checkpoint file {} was ignored and its work redone",
            p.display()
        );
    }
    if let Some(e) = &s.write_error {
        eprintln!("warning: could not save finished work ({e}); nothing more was saved");
    }
    if !quiet && ck.resumed() {
        eprintln!(
            "resumed: {} global basis, {} μ estimate and {} tiles reused",
            s.basis_reused, s.mu_reused, s.tiles_reused
        );
    }
    let dir = ck.dir().to_path_buf();
    if let Err(e) = ck.remove() {
        eprintln!("warning: could not delete {}: {e}", dir.display());
    }
}

const GIB: f64 = (1u64 << 30) as f64;

/// Memory this process may use: `MemAvailable`, or less when `RELIGHT_MEMORY_LIMIT` says so
/// (bytes, or with a `K`/`M`/`G` suffix).
fn memory_limit() -> anyhow::Result<u64> {
    let available = u64::try_from(bake::available_memory()).unwrap_or(u64::MAX);
    let Ok(v) = std::env::var("RELIGHT_MEMORY_LIMIT") else {
        return Ok(available);
    };
    let t = v.trim();
    let (digits, unit) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => (&t[..i], c.to_ascii_uppercase()),
        _ => (t, 'B'),
    };
    let shift = match unit {
        'B' => 0,
        'K' => 10,
        'M' => 20,
        'G' => 30,
        _ => bail!("RELIGHT_MEMORY_LIMIT={v}: the unit must be K, M or G"),
    };
    let n: f64 = digits
        .trim()
        .parse()
        .ok()
        .filter(|n: &f64| n.is_finite() && *n > 0.0)
        .with_context(|| format!("RELIGHT_MEMORY_LIMIT={v} is not a positive size"))?;
    Ok(((n * (1u64 << shift) as f64) as u64).min(available))
}

/// Refuses, before any work starts, a bake whose tracing and compression cannot fit in memory:
/// the bake's own estimate plus the compression's with a single global basis vector (the least
/// any N needs) must fit. When the compression's bound for the largest possible N does not fit,
/// the bake goes on with a warning: N is only known once the basis is fitted, and is usually far
/// below that bound.
fn check_memory(
    settings: &bake::BakeSettings,
    cs: &compress::CompressSettings,
    triangles: usize,
    quiet: bool,
) -> anyhow::Result<()> {
    let (w, h) = (settings.width as usize, settings.height as usize);
    let lights = 6usize
        .saturating_mul(settings.cube)
        .saturating_mul(settings.cube);
    let trace = u64::try_from(bake::memory_estimate(settings, triangles)).unwrap_or(u64::MAX);
    let least = compress::memory_estimate_for(cs, w, h, lights, 1);
    let most = compress::memory_estimate(cs, w, h, lights);
    let limit = memory_limit()?;
    let gib = |b: u64| b as f64 / GIB;
    if trace.saturating_add(least) > limit {
        bail!(
            "a {w}x{h} bake with cube R={} ({lights} lights) needs at least {:.2} GiB \
             (tracing {:.2} GiB + compression {:.2} GiB with a single basis vector; up to {:.2} GiB \
             for the largest N) but only {:.2} GiB of memory is available; use a smaller --res \
             or --cube",
            settings.cube,
            gib(trace.saturating_add(least)),
            gib(trace),
            gib(least),
            gib(most),
            gib(limit),
        );
    }
    if trace.saturating_add(most) > limit && !quiet {
        eprintln!(
            "warning: this bake may need up to {:.2} GiB if the global basis is large, and {:.2} GiB \
             is available (it needs at least {:.2} GiB)",
            gib(trace.saturating_add(most)),
            gib(limit),
            gib(trace.saturating_add(least)),
        );
    }
    Ok(())
}
