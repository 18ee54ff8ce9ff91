//! Efficiency at equal image error (docs/design.md §5): the default scene baked at the paper's
//! cube R = 32 with the default bake's effects, compressed by the default (`image-adaptive`,
//! ε = 0.05); then global PCA at ever tighter ‖T − T̃‖ tolerances until its worst probe image
//! error is no larger than the default's (the other baselines are on `relight analyze`'s
//! front). Prints each model's cost,
//! image error, compression time and frame time on the headless adapter (lavapipe here), and
//! the cost ratios the design targets (≤ 1/4 of global PCA's at 256², ≤ 1/6 at 512²).
//!
//! `cargo bench -p relight --bench efficiency` (256²); `-- --res 256,512` for more sides,
//! `-- --global 0.001,0.0005` for the tolerances global PCA tries (`none`: the default model
//! alone). Under `cargo test --benches` it runs one 32² side at R = 8.

use std::time::Instant;

mod common;

use compress::accuracy::ProbeSet;
use compress::probe_reference::ProbeReference;
use compress::{CompressSettings, DenseSource, Method, Model};

/// The default bake's tolerance and the interreflection threshold it implies (a third of it,
/// per mille: `relight bake`'s effect plan).
const DEFAULT_TOLERANCE: f64 = 0.05;
const BOUNCES_ABOVE_PERMILLE: u32 = 17;

/// ‖T − T̃‖/‖T‖ tolerances tried for global PCA, loosest first (at ε = 0.005 its worst probe
/// error is still six times the default's on the default scene).
const BASELINE_TOLERANCES: [f64; 4] = [0.002, 0.001, 5e-4, 2e-4];

/// Frames timed per model; the fastest and the median are printed.
const FRAMES: usize = 9;

/// One compressed model and what it measured.
struct Point {
    method: String,
    tolerance: f64,
    cost: f64,
    worst: f64,
    median: f64,
    compress_s: f64,
    frame_min_ms: f64,
    frame_median_ms: f64,
}

/// The scene's albedo and normals, which a model carries for the renderer.
struct Surface {
    albedo: Vec<[f32; 3]>,
    normal: Vec<[f32; 3]>,
}

fn compress(
    dense: &DenseSource,
    probes: &ProbeSet,
    surface: &Surface,
    method: Method,
    tolerance: f64,
) -> anyhow::Result<(Model, f64)> {
    let cs = CompressSettings {
        tolerance,
        method,
        ..Default::default()
    };
    let t = Instant::now();
    let mut model = if method == Method::ImageAdaptive {
        compress::compress_image(dense, &cs, probes, &|_| {})?.0
    } else {
        compress::compress(dense, &cs, &|_| {})?.0
    };
    let seconds = t.elapsed().as_secs_f64();
    model.albedo = surface.albedo.clone();
    model.normal = surface.normal.clone();
    Ok((model, seconds))
}

/// Fastest and median of [`FRAMES`] whole frames (the light changes every frame).
fn frame_times(gpu: &render::Gpu, model: &Model) -> anyhow::Result<(f64, f64)> {
    let env = render::env::sky_environment(&render::SkyParams::default());
    let (d, q) = (&gpu.device, &gpu.queue);
    let mut rl = render::Relighter::new(d, q, model, &env)?;
    let cpu = gpu.adapter_info.device_type == eframe::wgpu::DeviceType::Cpu;
    let mut ms = Vec::new();
    for i in 0..=FRAMES {
        rl.invalidate();
        let params = render::FrameParams {
            yaw_deg: 10.0 * i as f32,
            ..Default::default()
        };
        let t = rl.render(d, q, &params)?.frame_ms(cpu);
        if i > 0 {
            ms.push(t); // the first frame uploads and compiles
        }
    }
    ms.sort_by(f64::total_cmp);
    Ok((ms[0], ms[ms.len() / 2]))
}

fn measure(
    dense: &DenseSource,
    probes: &ProbeSet,
    surface: &Surface,
    reference: &ProbeReference,
    gpu: &render::Gpu,
    method: Method,
    tolerance: f64,
) -> anyhow::Result<Point> {
    let (model, compress_s) = compress(dense, probes, surface, method, tolerance)?;
    let e = reference.errors(&model, probes)?;
    let (frame_min_ms, frame_median_ms) = frame_times(gpu, &model)?;
    let p = Point {
        method: method.to_string(),
        tolerance,
        cost: model.cost_per_pixel(),
        worst: e.worst,
        median: e.median,
        compress_s,
        frame_min_ms,
        frame_median_ms,
    };
    println!(
        "{:>16} {:>8} {:>9.1} {:>9.4} {:>9.4} {:>10.1} {:>9.1} {:>9.1}",
        p.method,
        p.tolerance,
        p.cost,
        p.worst,
        p.median,
        p.compress_s,
        p.frame_min_ms,
        p.frame_median_ms
    );
    Ok(p)
}

/// Global PCA at each tolerance until its worst probe error is within the default model's.
fn global_at_equal_error(
    dense: &DenseSource,
    probes: &ProbeSet,
    surface: &Surface,
    reference: &ProbeReference,
    gpu: &render::Gpu,
    tolerances: &[f64],
    default: &Point,
) -> anyhow::Result<()> {
    for &tol in tolerances {
        let p = measure(dense, probes, surface, reference, gpu, Method::Global, tol)?;
        if p.worst <= default.worst {
            println!(
                "  global reaches the default's worst error {:.4} at ε = {}: cost {:.1}/px, \
                 default / global = 1/{:.2} in cost, 1/{:.2} in frame time",
                default.worst,
                p.tolerance,
                p.cost,
                p.cost / default.cost,
                p.frame_min_ms / default.frame_min_ms
            );
            return Ok(());
        }
    }
    println!(
        "  global does not reach the default's worst error {:.4} down to ε = {}",
        default.worst,
        tolerances[tolerances.len() - 1]
    );
    Ok(())
}

fn side(res: u32, cube: usize, gpu: &render::Gpu, tolerances: &[f64]) -> anyhow::Result<()> {
    let settings = bake::BakeSettings {
        width: res,
        height: res,
        cube,
        bounces: bake::Bounces::AutoAbove(BOUNCES_ABOVE_PERMILLE),
        ..Default::default()
    };
    let (dense, baker, trace_s) = common::trace(&settings)?;
    let probes = render::probes::probe_set(
        baker.cubemap(),
        render::probes::ProbeKinds::ALL,
        render::probes::DEFAULT_SEED,
    )?;
    let g = baker.gbuffer();
    let surface = Surface {
        albedo: g.albedo.clone(),
        normal: g.normal.clone(),
    };
    drop(baker);
    let reference = ProbeReference::new(&dense, &probes)?;
    let active = reference.active.len();
    println!(
        "\n{res}² R = {cube}: {active} surface pixels, {} lights, traced in {trace_s:.1} s, {} probes",
        dense.lights,
        probes.len()
    );
    println!(
        "{:>16} {:>8} {:>9} {:>9} {:>9} {:>10} {:>9} {:>9}",
        "method", "ε", "cost/px", "worst", "median", "compress s", "frame min", "frame med"
    );
    let default = measure(
        &dense,
        &probes,
        &surface,
        &reference,
        gpu,
        Method::ImageAdaptive,
        DEFAULT_TOLERANCE,
    )?;
    if !tolerances.is_empty() {
        global_at_equal_error(
            &dense, &probes, &surface, &reference, gpu, tolerances, &default,
        )?;
    }
    println!(
        "  dense T·L: {} multiply-adds per pixel (default / dense = 1/{:.2})",
        dense.lights,
        dense.lights as f64 / default.cost
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    // `cargo test --benches` runs this without `--bench`: one small side.
    let full = args.iter().any(|a| a == "--bench");
    let sides = match common::list(&args, "--res", "256,512")? {
        Some(sides) => sides,
        None if full => vec![256],
        None => vec![32],
    };
    let cube = if full { 32 } else { 8 };
    let tolerances: Vec<f64> = match args.iter().position(|a| a == "--global") {
        Some(i) => match args.get(i + 1).map(String::as_str) {
            Some("none") => Vec::new(),
            Some(list) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
            None => anyhow::bail!("--global needs a list, e.g. 0.001,0.0005, or none"),
        },
        None if full => BASELINE_TOLERANCES.to_vec(),
        None => BASELINE_TOLERANCES[..2].to_vec(),
    };
    let gpu = render::Gpu::new_headless()?;
    println!(
        "adapter: {} ({:?})",
        gpu.adapter_info.name, gpu.adapter_info.device_type
    );
    for res in sides {
        side(res, cube, &gpu, &tolerances)?;
    }
    Ok(())
}
