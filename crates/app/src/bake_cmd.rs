//! `relight bake`: scene → effect plan → transport rows → compressed model.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail, ensure};
use compress::{Checkpoint, CompressSettings, Fingerprint};
use serde_json::json;

use crate::cli::{BakeArgs, parse_res};
use crate::pipeline::progress_bar;
use crate::source::BakeSource;

/// Largest uncompressed T that `--raw` writes (it is held in memory once).
const RAW_LIMIT_BYTES: usize = 2 << 30;

/// The bake settings the flags ask for, each flag checked and named in its error.
pub(crate) fn settings(args: &BakeArgs) -> anyhow::Result<bake::BakeSettings> {
    let (width, height) = parse_res(&args.res).with_context(|| format!("--res {}", args.res))?;
    ensure!(
        (1..=bake::baker::MAX_CUBE).contains(&args.cube),
        "--cube {} is outside 1..={} (the light domain has 6·R² texels)",
        args.cube,
        bake::baker::MAX_CUBE
    );
    for (flag, v) in [
        ("--texel-samples", args.texel_samples),
        ("--camera-samples", args.camera_samples),
    ] {
        ensure!(
            (1..=bake::baker::MAX_SAMPLES).contains(&v),
            "{flag} {v} is outside 1..={}",
            bake::baker::MAX_SAMPLES
        );
    }
    if let (Some(e), Some(t)) = (args.eye, args.target) {
        ensure!(e != t, "--eye and --target are the same point");
    }
    let v = |a: Option<[f32; 3]>| a.map(glam::Vec3::from_array);
    Ok(bake::BakeSettings {
        width,
        height,
        cube: args.cube,
        texel_samples: args.texel_samples,
        camera_samples: args.camera_samples,
        shadows: (args.shadows.parse())
            .map_err(|e: bake::BakeError| anyhow!("--shadows {}: {e}", args.shadows))?,
        glossy: (args.glossy.parse())
            .map_err(|e: bake::BakeError| anyhow!("--glossy {}: {e}", args.glossy))?,
        bounces: (args.bounces.parse())
            .map_err(|e: bake::BakeError| anyhow!("--bounces {}: {e}", args.bounces))?,
        camera: bake::CameraOverride {
            eye: v(args.eye),
            target: v(args.target),
            up: v(args.up),
            fov_deg: args.fov,
        },
    })
}

/// The compression settings the flags ask for, checked as `compress` checks them, so that a
/// typo is refused, naming its flag, before `OUTPUT.partial/` is touched.
fn compress_settings(args: &BakeArgs) -> anyhow::Result<CompressSettings> {
    let method: compress::Method = args
        .method
        .parse()
        .map_err(|e| anyhow!("--method {}: {e}", args.method))?;
    let t = args.tolerance;
    ensure!(
        (0.0..=1.0).contains(&t),
        "--tolerance {t} is outside [0, 1] (it is the relative error ε the model may have)"
    );
    if let Some(e) = args.energy {
        ensure!(
            e > 0.0 && e <= 1.0,
            "--energy {e} is outside (0, 1] (the fraction of T's energy the global basis keeps)"
        );
    }
    ensure!(
        args.n_stable >= 0.0,
        "--n-stable {} must be ≥ 0 (a fraction of N, or inf)",
        args.n_stable
    );
    ensure!(args.sample_rows >= 1, "--sample-rows must be at least 1");
    ensure!(args.tile >= 1, "--tile must be at least 1");
    Ok(CompressSettings {
        tolerance: t,
        energy: args.energy,
        method,
        seed: args.seed,
        tile: args.tile,
        sample_rows: args.sample_rows,
        n_stable: args.n_stable,
        ..Default::default()
    })
}

/// Bytes of the uncompressed T that `--raw` holds in memory (0 without `--raw`), refused
/// beyond [`RAW_LIMIT_BYTES`].
fn raw_bytes(args: &BakeArgs, settings: &bake::BakeSettings) -> anyhow::Result<u64> {
    if args.raw.is_none() {
        return Ok(0);
    }
    let pixels = settings.width as u64 * settings.height as u64;
    let lights = 6 * settings.cube as u64 * settings.cube as u64;
    let bytes = pixels.saturating_mul(lights).saturating_mul(4);
    ensure!(
        bytes <= RAW_LIMIT_BYTES as u64,
        "--raw would hold the uncompressed T of {pixels} pixels × {lights} lights = {:.1} GiB; \
         it is meant for small images (limit {} GiB)",
        bytes as f64 / GIB,
        RAW_LIMIT_BYTES >> 30
    );
    Ok(bytes)
}

/// Refuses `-o` and `--raw` paths that are the scene, each other, a folder or not writable.
fn check_outputs(args: &BakeArgs) -> anyhow::Result<()> {
    let scene = Path::new(&args.scene);
    let inputs: Vec<(&str, &Path)> = if args.scene == "default" {
        Vec::new()
    } else {
        vec![("scene", scene)]
    };
    crate::output_check::check_output("-o", &args.output, &inputs)?;
    if let Some(raw) = &args.raw {
        crate::output_check::check_output("--raw", raw, &inputs)?;
        ensure!(
            !crate::output_check::same_target(raw, &args.output),
            "--raw {} and -o name the same file",
            raw.display()
        );
    }
    Ok(())
}

pub(crate) fn run(args: &BakeArgs) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let settings = settings(args)?;
    let cs = compress_settings(args)?;
    raw_bytes(args, &settings)?;
    let limit = memory_limit()?;
    check_outputs(args)?;
    let lock = crate::lock::OutputLock::acquire(&args.output)?;
    let partial = partial_dir(&args.output);
    let had_partial = partial.exists();
    let result = run_bake(args, &settings, &cs, limit, t_start);
    if result.is_err() && !had_partial {
        // A checkpoint folder that received no work (a full disk refused its manifest, or
        // the bake failed before its first file) goes; `remove_dir` leaves a non-empty one.
        let _ = std::fs::remove_dir(&partial);
    }
    drop(lock);
    result
}

/// The bake itself, once its flags and outputs are checked and its output is locked.
fn run_bake(
    args: &BakeArgs,
    settings: &bake::BakeSettings,
    cs: &CompressSettings,
    limit: u64,
    t_start: Instant,
) -> anyhow::Result<()> {
    let options = bake::LoadOptions {
        allow_outside_paths: args.allow_outside_paths,
    };
    let scene = if args.scene == "default" {
        bake::default_scene()
    } else {
        bake::load_scene_with(Path::new(&args.scene), options)
            .with_context(|| format!("loading scene {}", args.scene))?
    };
    // What the loader skipped or ignored (an extension, a texture it may not read, skipped
    // triangles) is said, even with --quiet: the model differs from the file.
    for w in scene.warnings() {
        eprintln!("warning: {w}");
    }
    check_memory(args, settings, cs, scene.triangle_count(), limit)?;
    let baker = bake::Baker::new(&scene, settings).context("preparing the bake")?;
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
        Some(d) => crate::pipeline::compress_with_progress(d, &baker, cs, None, args.quiet)?,
        None => {
            let source = BakeSource { baker: &baker };
            if !args.no_checkpoint {
                let fp = crate::source::fingerprint(&args.scene, settings, &baker)?;
                checkpoint = Some(open_checkpoint(args, &source, cs, &fp)?);
            }
            crate::pipeline::compress_with_progress(
                &source,
                &baker,
                cs,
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
        crate::stdout::print(&serde_json::to_string_pretty(&summary)?)?;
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
/// (see [`parse_size`]).
fn memory_limit() -> anyhow::Result<u64> {
    let available = u64::try_from(bake::available_memory()).unwrap_or(u64::MAX);
    let Ok(v) = std::env::var("RELIGHT_MEMORY_LIMIT") else {
        return Ok(available);
    };
    let n = parse_size(&v).map_err(|why| anyhow!("RELIGHT_MEMORY_LIMIT={v}: {why}"))?;
    Ok(n.min(available))
}

/// A size in bytes: a positive number, optionally followed by a unit: `K`, `M`, `G`, `T` or
/// `KiB` … `TiB` (powers of 1024), `KB` … `TB` (powers of 1000) or `B`, in any case and with
/// or without a space (`8G`, `512MiB`, `10MB`, `1.5 GiB`, `4096`).
fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    // The unit is the trailing run of letters ("1e30" has none: its `e` is an exponent's).
    let split = t
        .rfind(|c: char| !c.is_ascii_alphabetic())
        .map_or(0, |i| i + 1);
    let (digits, unit) = (t[..split].trim(), t[split..].to_ascii_uppercase());
    let scale: f64 = match unit.as_str() {
        "" | "B" => 1.0,
        "K" | "KIB" => 1024.0,
        "M" | "MIB" => 1024f64.powi(2),
        "G" | "GIB" => 1024f64.powi(3),
        "T" | "TIB" => 1024f64.powi(4),
        "KB" => 1e3,
        "MB" => 1e6,
        "GB" => 1e9,
        "TB" => 1e12,
        _ => {
            return Err(format!(
                "unknown unit {:?} (use K, M, G, T, KiB … TiB, KB … TB or B)",
                &t[split..]
            ));
        }
    };
    let n: f64 = digits
        .parse()
        .map_err(|_| format!("{digits:?} is not a number"))?;
    let bytes = n * scale;
    if !(bytes.is_finite() && bytes >= 1.0) {
        return Err("not a positive size".into());
    }
    Ok(bytes.min(u64::MAX as f64) as u64)
}

/// Refuses, before any work starts, a bake whose tracing and compression cannot fit in memory:
/// the bake's own estimate plus the compression's with a single global basis vector (the least
/// any N needs) must fit. When the compression's bound for the largest possible N does not fit
/// (N is only known once the basis is fitted, and is usually far below that bound), the bake
/// is held to the limit ([`crate::memory_guard::hold_to`]): it goes on, and stops with a
/// message if it needs more.
fn check_memory(
    args: &BakeArgs,
    settings: &bake::BakeSettings,
    cs: &compress::CompressSettings,
    triangles: usize,
    limit: u64,
) -> anyhow::Result<()> {
    let (w, h) = (settings.width as usize, settings.height as usize);
    let lights = 6usize
        .saturating_mul(settings.cube)
        .saturating_mul(settings.cube);
    // The tracing, and the dense T that `--raw` holds beside the compression.
    let trace = u64::try_from(bake::memory_estimate(settings, triangles))
        .unwrap_or(u64::MAX)
        .saturating_add(raw_bytes(args, settings)?);
    let least = compress::memory_estimate_for(cs, w, h, lights, 1);
    let most = compress::memory_estimate(cs, w, h, lights);
    let gib = |b: u64| b as f64 / GIB;
    if trace.saturating_add(least) > limit {
        bail!(
            "a {w}x{h} bake with cube R={} ({lights} lights) needs at least {:.2} GiB \
             ({} {:.2} GiB + compression {:.2} GiB with a single basis vector; up to {:.2} GiB \
             for the largest N) but only {:.2} GiB of memory is available; use a smaller --res \
             or --cube",
            settings.cube,
            gib(trace.saturating_add(least)),
            if args.raw.is_some() {
                "tracing and --raw's T"
            } else {
                "tracing"
            },
            gib(trace),
            gib(least),
            gib(most),
            gib(limit),
        );
    }
    let most = trace.saturating_add(most);
    if most > limit {
        let message = format!(
            "error: the bake reached its memory limit of {:.2} GiB (it may need up to {:.2} GiB \
             with a large global basis) and stopped; its finished work is in {} (--resume \
             continues it with more memory); a smaller --res or --cube, or a larger \
             --tolerance, needs less",
            gib(limit),
            gib(most),
            partial_dir(&args.output).display(),
        );
        let lock = crate::lock::lock_path(&args.output);
        let held = crate::memory_guard::hold_to(limit, message, &lock);
        if !args.quiet {
            eprintln!(
                "warning: this bake may need up to {:.2} GiB if the global basis is large, and \
                 {:.2} GiB is available (it needs at least {:.2} GiB){}",
                gib(most),
                gib(limit),
                gib(trace.saturating_add(least)),
                if held {
                    "; it is held to that and stops with a message if it needs more"
                } else {
                    ""
                }
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_take_the_usual_units() {
        let mib = 1u64 << 20;
        assert_eq!(parse_size("10MB"), Ok(10_000_000));
        assert_eq!(parse_size("8G"), Ok(8 << 30));
        assert_eq!(parse_size("512MiB"), Ok(512 * mib));
        assert_eq!(parse_size("1.5 gib"), Ok(3 << 29));
        assert_eq!(parse_size("4096"), Ok(4096));
        assert_eq!(parse_size("1e3"), Ok(1000));
        assert_eq!(parse_size(" 64k "), Ok(64 << 10));
        assert!(
            parse_size("8 parsecs")
                .unwrap_err()
                .contains("unknown unit")
        );
        assert!(parse_size("0").unwrap_err().contains("positive"));
        assert!(parse_size("-1").is_err() && parse_size("").is_err());
        assert!(parse_size("nan").is_err() && parse_size("inf").is_err());
        assert!(parse_size("MB").is_err());
    }
}
