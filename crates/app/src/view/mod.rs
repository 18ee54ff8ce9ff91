//! `relight view`: the desktop relighter (eframe + egui-wgpu sharing one wgpu device with
//! `render`).
//!
//! The window shows the relit image, lets the user turn the light (drag, sliders, auto-rotate),
//! and puts the paper's ideas on screen: the cost panel (c/p, speed-ups), the block subdivision
//! coloured by `n_i`, the histogram of block sizes and dimensionality versus patch area. Bakes
//! and file loads run on background threads ([`jobs`]); the relight pass runs only when the
//! light, exposure or accuracy changed.
//!
//! `--screenshot OUT --frames N` renders N frames in the real window, saves the window and exits
//! ([`script`]); the Xvfb test in `tests/view.rs` drives it that way.

mod app;
mod dialog;
mod jobs;
mod light;
mod overlay;
mod panels;
mod script;
mod stats;

use std::path::PathBuf;

use anyhow::{Context, bail, ensure};

/// `relight view`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ViewArgs {
    /// A .relight model, a .gltf / .glb scene to bake, or nothing for the built-in default scene
    /// (baked on first start and cached on disk).
    pub(crate) model: Option<PathBuf>,
    /// Image size of a bake started by the app (square), or WxH.
    #[arg(long, default_value = "128")]
    pub(crate) res: String,
    /// Cubemap resolution R of a bake started by the app.
    #[arg(long, default_value_t = 16)]
    pub(crate) cube: usize,
    /// Tolerance ε of a bake started by the app.
    #[arg(long, default_value_t = 0.05)]
    pub(crate) tolerance: f64,
    /// Compression method of a bake started by the app.
    #[arg(long, default_value = "adaptive")]
    pub(crate) method: String,
    /// The initial light and display.
    #[command(flatten)]
    pub(crate) light: crate::cli::LightArgs,
    /// Start with the block-subdivision overlay on.
    #[arg(long)]
    pub(crate) overlay: bool,
    /// Start with the light auto-rotating (relights every frame).
    #[arg(long)]
    pub(crate) auto_rotate: bool,
    /// Auto-rotate speed, degrees of yaw per second.
    #[arg(long, default_value_t = 30.0, allow_hyphen_values = true)]
    pub(crate) speed: f32,
    /// Window inner size in points, WxH.
    #[arg(long, default_value = "1200x760")]
    pub(crate) window: String,
    /// Render `--frames` frames, save the window to this file (.png or .ppm) and exit.
    #[arg(long)]
    pub(crate) screenshot: Option<PathBuf>,
    /// Frames to render (after the model is ready) before the screenshot.
    #[arg(long, default_value_t = 10)]
    pub(crate) frames: u32,
    /// With `--screenshot`: write frame, timing, buffer-write and layout counters to this JSON.
    #[arg(long)]
    pub(crate) stats_json: Option<PathBuf>,
    /// With `--screenshot`: drag across the image with injected pointer events first (the
    /// buffer-write counters before and after go to `--stats-json`).
    #[arg(long)]
    pub(crate) simulate_drag: bool,
    /// Bake the default scene again instead of loading it from the cache.
    #[arg(long)]
    pub(crate) no_cache: bool,
}

/// Runs the desktop app until its window closes (or, with `--screenshot`, until the window is
/// saved).
pub(crate) fn run(args: &ViewArgs) -> anyhow::Result<()> {
    if args.stats_json.is_some() && args.screenshot.is_none() {
        bail!("--stats-json needs --screenshot");
    }
    if args.simulate_drag && args.screenshot.is_none() {
        bail!("--simulate-drag needs --screenshot");
    }
    let tonemap = args.light.frame_params()?.tonemap;
    // The files a scripted run writes are checked before the window opens, as every output is.
    let inputs: Vec<(&str, &std::path::Path)> =
        args.model.iter().map(|m| ("input", m.as_path())).collect();
    for (flag, out) in [
        ("--screenshot", &args.screenshot),
        ("--stats-json", &args.stats_json),
    ] {
        if let Some(out) = out {
            crate::output_check::check_output(flag, out, &inputs)?;
        }
    }
    if let Some(shot) = &args.screenshot {
        let ext = shot.extension().and_then(|e| e.to_str());
        if !ext.is_some_and(|e| e.eq_ignore_ascii_case("png") || e.eq_ignore_ascii_case("ppm")) {
            bail!("--screenshot {} must end in .png or .ppm", shot.display());
        }
        if let Some(stats) = &args.stats_json {
            ensure!(
                !crate::output_check::same_target(stats, shot),
                "--stats-json {} and --screenshot name the same file",
                stats.display()
            );
        }
    }
    let (w, h) = crate::cli::parse_res(&args.window).context("--window")?;
    let outcome = script::Outcome::default();
    let options = eframe::NativeOptions {
        viewport: eframe::egui::ViewportBuilder::default()
            .with_title("relight")
            .with_inner_size([w as f32, h as f32]),
        renderer: eframe::Renderer::Wgpu,
        // A scripted run measures the frame rate the relighter reaches, not the display's.
        wgpu_options: app::wgpu_configuration(args.screenshot.is_none()),
        ..Default::default()
    };
    let app_args = args.clone();
    let app_outcome = outcome.clone();
    eframe::run_native(
        "relight",
        options,
        Box::new(move |cc| {
            let app = app::ViewerApp::new(cc, app_args, tonemap, app_outcome)?;
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the window could not run: {e}"))?;
    outcome.finish(args)
}
