//! `relight render`: relight a model under an environment and save the image.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, bail, ensure};
use serde_json::json;

use crate::cli::RenderArgs;

/// Frames timed after one warm-up frame; the median is reported.
const TIMED_FRAMES: usize = 5;

pub(crate) fn environment(args: &RenderArgs) -> anyhow::Result<render::Environment> {
    if args.light.env == "sky" {
        Ok(render::sky_environment(&render::SkyParams {
            sun_elevation_deg: args.light.sun_elevation,
            sun_azimuth_deg: args.light.sun_azimuth,
            ..Default::default()
        }))
    } else {
        render::load_environment(Path::new(&args.light.env))
            .with_context(|| format!("loading environment {}", args.light.env))
    }
}

pub(crate) fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let model = compress::Model::read(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?;
    let env = environment(args)?;
    let params = args.light.frame_params()?;

    let (linear, adapter, backend, frame_ms, cost_per_pixel) = if args.cpu {
        let t = Instant::now();
        let rgb = render::cpu::render(&model, &env, &params)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let rgb: Vec<[f32; 3]> = rgb
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect();
        (
            rgb,
            "cpu (f64 twin)".to_string(),
            "cpu".to_string(),
            ms,
            model.cost_per_pixel(),
        )
    } else {
        let gpu = render::Gpu::new_headless().context("opening a GPU adapter")?;
        let mut relighter = render::Relighter::new(&gpu.device, &gpu.queue, &model, &env)?;
        relighter.render(&gpu.device, &gpu.queue, &params)?;
        let mut times = Vec::with_capacity(TIMED_FRAMES);
        let mut cost = model.cost_per_pixel();
        // Whole frames (a repeated frame would reuse everything but the output copy), timed as
        // FrameStats::frame_ms says.
        let cpu_adapter = gpu.adapter_info.device_type == eframe::wgpu::DeviceType::Cpu;
        for _ in 0..TIMED_FRAMES {
            relighter.invalidate();
            let stats = relighter.render(&gpu.device, &gpu.queue, &params)?;
            times.push(stats.frame_ms(cpu_adapter));
            cost = stats.cost_per_pixel;
        }
        times.sort_by(f64::total_cmp);
        let img = relighter.read_linear(&gpu.device, &gpu.queue)?;
        (
            img.rgb,
            gpu.adapter_info.name.clone(),
            format!("{:?}", gpu.adapter_info.backend),
            times[times.len() / 2],
            cost,
        )
    };
    if linear.iter().flatten().any(|v| !v.is_finite()) {
        bail!("the rendered image has non-finite pixels: the model or environment is damaged");
    }

    let rel_error = match &args.reference {
        Some(path) => Some(reference_error(&model, &env, &params, path, &linear)?),
        None => None,
    };

    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("exr") => render::save_exr(
            &args.output,
            &render::Image {
                width: model.width,
                height: model.height,
                rgb: linear.clone(),
            },
        )?,
        Some("png") => {
            let rgba = render::tonemap_to_srgb8(&linear, params.exposure_ev, params.tonemap);
            render::save_png(&args.output, model.width, model.height, &rgba)?
        }
        _ => bail!("output {} must end in .png or .exr", args.output.display()),
    }

    if args.json {
        let mut s = json!({
            "width": model.width,
            "height": model.height,
            "adapter": adapter,
            "backend": backend,
            "frame_ms": frame_ms,
            "cost_per_pixel": cost_per_pixel,
            "output": args.output.display().to_string(),
        });
        if let Some(e) = rel_error {
            s["rel_error"] = json!(e);
        }
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        eprintln!(
            "{}×{} on {adapter} ({backend}): {frame_ms:.3} ms per frame, {cost_per_pixel:.1} multiply-adds per pixel",
            model.width, model.height
        );
        if let Some(e) = rel_error {
            eprintln!("relative error against the uncompressed T·L: {e:.5}");
        }
        eprintln!("wrote {}", args.output.display());
    }
    Ok(())
}

/// Relative RMS error of the rendered surface pixels against `a ⊙ (T L)` computed in f64 from
/// the uncompressed T of `bake --raw`.
fn reference_error(
    model: &compress::Model,
    env: &render::Environment,
    params: &render::FrameParams,
    t_path: &Path,
    linear: &[[f32; 3]],
) -> anyhow::Result<f64> {
    let (rows, cols, t) = crate::npy::read_f32_matrix(t_path)?;
    let pixels = model.width as usize * model.height as usize;
    ensure!(
        rows == pixels && cols == model.lights(),
        "{} is {rows} × {cols}, but the model needs {pixels} pixels × {} lights",
        t_path.display(),
        model.lights()
    );
    let cube = bake::Cubemap::new(model.cube as usize);
    let light = env.project(&cube, params.rotation());
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, row) in t.chunks_exact(cols).enumerate() {
        if model.mask[x] == 0 {
            continue;
        }
        let mut b = [0.0f64; 3];
        for (tj, lj) in row.iter().zip(&light) {
            for c in 0..3 {
                b[c] += *tj as f64 * lj[c];
            }
        }
        for c in 0..3 {
            let r = model.albedo[x][c] as f64 * b[c];
            num += (linear[x][c] as f64 - r).powi(2);
            den += r * r;
        }
    }
    Ok((num / den.max(f64::MIN_POSITIVE)).sqrt())
}
