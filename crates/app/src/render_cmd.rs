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

/// The output format, told by the extension of `-o`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Png,
    Exr,
}

/// Checks the flags and the output path before anything is read: the format, the frame
/// parameters, and that `-o` is none of the inputs and can be written.
fn check_args(args: &RenderArgs) -> anyhow::Result<(Format, render::FrameParams)> {
    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let format = match ext.as_deref() {
        Some("exr") => Format::Exr,
        Some("png") => Format::Png,
        _ => bail!("-o {} must end in .png or .exr", args.output.display()),
    };
    let params = args.light.frame_params()?;
    if format == Format::Exr
        && (args.light.exposure != 0.0 || params.tonemap != render::Tonemap::default())
    {
        eprintln!(
            "warning: --exposure and --tonemap shape PNG output only; {} holds the linear image",
            args.output.display()
        );
    }
    let env = Path::new(&args.light.env);
    let mut inputs = vec![("model", args.model.as_path())];
    if args.light.env != "sky" {
        inputs.push(("environment", env));
    }
    if let Some(r) = &args.reference {
        inputs.push(("reference", r.as_path()));
    }
    crate::output_check::check_output("-o", &args.output, &inputs)?;
    if let Some(out) = &args.reference_out {
        ensure!(
            out.extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase)
                == Some("png".into()),
            "--reference-out {} must end in .png",
            out.display()
        );
        inputs.push(("-o", args.output.as_path()));
        crate::output_check::check_output("--reference-out", out, &inputs)?;
    }
    Ok((format, params))
}

pub(crate) fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let (format, params) = check_args(args)?;
    let model = compress::Model::read(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?;
    let env = environment(args)?;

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
    // The model and the environment were checked finite when read: a non-finite pixel is an
    // f32 overflow of their product.
    if let Some(i) = linear.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        let w = model.width as usize;
        bail!(
            "pixel (row {}, column {}) of the rendered image is not finite: the light times \
             the model overflows f32 (largest {:e}); the environment is too bright, scale it \
             down",
            i / w,
            i % w,
            f32::MAX
        );
    }

    let rel_error = match &args.reference {
        Some(path) => Some(reference_error(
            &model,
            &env,
            &params,
            path,
            &linear,
            args.probe_seed,
        )?),
        None => None,
    };
    if let (Some(r), Some(out)) = (&rel_error, &args.reference_out) {
        let rgba = render::tonemap_to_srgb8(&r.reference_rgb, params.exposure_ev, params.tonemap);
        render::save_png(out, model.width, model.height, &rgba)
            .with_context(|| format!("--reference-out {}", out.display()))?;
    }

    match format {
        Format::Exr => render::save_exr(
            &args.output,
            &render::Image {
                width: model.width,
                height: model.height,
                rgb: linear.clone(),
            },
        )?,
        Format::Png => {
            let rgba = render::tonemap_to_srgb8(&linear, params.exposure_ev, params.tonemap);
            render::save_png(&args.output, model.width, model.height, &rgba)?
        }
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
        if let Some(r) = &rel_error {
            s["rel_error"] = json!(r.plain);
            s["image_error"] = json!(r.image);
            s["probe_error"] = json!({
                "worst": r.probes.worst,
                "worst_probe": r.probe_names[r.probes.worst_probe],
                "median": r.probes.median,
                "worst_p95": r.probes.worst_p95,
                "probes": r.probe_names.len(),
            });
            s["seam_ratio"] = json!({
                "grid16": { "rendered": r.seams[0][0], "reference": r.seams[0][1] },
                "grid64": { "rendered": r.seams[1][0], "reference": r.seams[1][1] },
            });
        }
        crate::stdout::print(&serde_json::to_string_pretty(&s)?)?;
    } else {
        eprintln!(
            "{}×{} on {adapter} ({backend}): {frame_ms:.3} ms per frame, {cost_per_pixel:.1} multiply-adds per pixel",
            model.width, model.height
        );
        if let Some(r) = &rel_error {
            eprintln!(
                "against the uncompressed a ⊙ (T·L): image error {:.4} (RMS of per-pixel relative \
                 luminance error), 95th percentile {:.4}, plain relative error {:.5}",
                r.image.rms, r.image.p95, r.plain
            );
            eprintln!(
                "under the {} probe lights: worst {:.4} ({}), median {:.4}, worst 95th percentile {:.4}",
                r.probe_names.len(),
                r.probes.worst,
                r.probe_names[r.probes.worst_probe],
                r.probes.median,
                r.probes.worst_p95
            );
            eprintln!(
                "block-grid steps over other steps (1 = no seams): {:.3} on the 16-px grid \
                 (uncompressed {:.3}), {:.3} on the 64-px grid (uncompressed {:.3})",
                r.seams[0][0], r.seams[0][1], r.seams[1][0], r.seams[1][1]
            );
        }
        eprintln!("wrote {}", args.output.display());
    }
    Ok(())
}

/// The rendered image against the uncompressed T of `bake --raw`.
struct Reference {
    /// Relative RMS error of the RGB surface pixels against `a ⊙ (T L)`.
    plain: f64,
    /// The image error (per-pixel relative luminance error with its floor) of this frame.
    image: compress::accuracy::ImageError,
    /// The model's image error under every probe light.
    probes: compress::accuracy::ProbeErrors,
    probe_names: Vec<String>,
    /// `[rendered, reference]` seam ratios at the 16-px and 64-px grids.
    seams: [[f64; 2]; 2],
    /// The reference image (surface pixels; the rendered background elsewhere).
    reference_rgb: Vec<[f32; 3]>,
}

/// Compares the rendered surface pixels with `a ⊙ (T L)` computed in f64 from the uncompressed
/// T of `bake --raw`, and the model with T under the probe lights.
fn reference_error(
    model: &compress::Model,
    env: &render::Environment,
    params: &render::FrameParams,
    t_path: &Path,
    linear: &[[f32; 3]],
    probe_seed: u64,
) -> anyhow::Result<Reference> {
    let pixels = model.width as usize * model.height as usize;
    let (rows, cols, t) = crate::npy::read_f32_matrix(t_path, pixels * model.lights())
        .with_context(|| format!("--reference {}", t_path.display()))?;
    ensure!(
        rows == pixels && cols == model.lights(),
        "{} is {rows} × {cols}, but the model needs {pixels} pixels × {} lights",
        t_path.display(),
        model.lights()
    );
    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
        bail!(
            "--reference {}: T at pixel {}, light {} is {}: the uncompressed T must be finite",
            t_path.display(),
            i / cols,
            i % cols,
            t[i]
        );
    }
    let cube = bake::Cubemap::new(model.cube as usize);
    let light = env.project(&cube, params.rotation());
    let (mut num, mut den) = (0.0f64, 0.0f64);
    let (mut lum_ref, mut lum) = (Vec::new(), Vec::new());
    let mut reference_rgb = linear.to_vec();
    let (mut full_ref, mut full) = (vec![0.0; pixels], vec![0.0; pixels]);
    for (x, row) in t.chunks_exact(cols).enumerate() {
        if model.mask[x] == 0 {
            continue;
        }
        let mut rgb_ref = [0.0f64; 3];
        let mut b = [0.0f64; 3];
        for (tj, lj) in row.iter().zip(&light) {
            for c in 0..3 {
                b[c] += *tj as f64 * lj[c];
            }
        }
        for c in 0..3 {
            let r = model.albedo[x][c] as f64 * b[c];
            rgb_ref[c] = r;
            num += (linear[x][c] as f64 - r).powi(2);
            den += r * r;
        }
        reference_rgb[x] = rgb_ref.map(|v| v as f32);
        full_ref[x] = render::probes::luminance(rgb_ref);
        full[x] = render::probes::luminance(linear[x].map(f64::from));
        lum_ref.push(full_ref[x]);
        lum.push(full[x]);
    }
    let (w, h) = (model.width as usize, model.height as usize);
    let dark = 0.01 * lum_ref.iter().sum::<f64>() / lum_ref.len().max(1) as f64;
    let seams = [SEAM_PERIOD, GROUP_PERIOD].map(|period| {
        [
            compress::accuracy::seam_ratio(&full, &model.mask, w, h, period, dark),
            compress::accuracy::seam_ratio(&full_ref, &model.mask, w, h, period, dark),
        ]
    });
    let image = compress::accuracy::image_error(&lum_ref, &lum, compress::accuracy::FLOOR);
    let set = render::probes::probe_set(&cube, render::probes::ProbeKinds::ALL, probe_seed)?;
    let source = compress::DenseSource {
        width: model.width as usize,
        height: model.height as usize,
        lights: cols,
        t,
        mask: model.mask.iter().map(|&m| m != 0).collect(),
    };
    let probes = compress::probe_reference::probe_errors(model, &source, &set)?;
    Ok(Reference {
        plain: (num / den.max(f64::MIN_POSITIVE)).sqrt(),
        image,
        probes,
        probe_names: set.names,
        seams,
        reference_rgb,
    })
}

/// The quadtree roots' grid and the budget groups' grid of `image-adaptive` models, where a
/// block seam would show (`seam_ratio`).
const SEAM_PERIOD: usize = compress::ROOT;
const GROUP_PERIOD: usize = 64;
