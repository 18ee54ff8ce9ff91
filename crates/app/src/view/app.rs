//! The window: state, the per-frame flow (poll jobs → UI → relight if the light changed), and
//! the GPU resources shared with egui-wgpu.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use eframe::egui;
use eframe::egui_wgpu;
use eframe::wgpu;

use super::ViewArgs;
use super::dialog::BakeDialog;
use super::jobs::{BakeRequest, Job, LoadedModel, SceneRef};
use super::light::{EnvChoice, LightState};
use super::script::{Outcome, Script};
use super::stats::ModelStats;

/// Device options: the adapter's full limits (large models need big storage buffers) and GPU
/// timestamps where the adapter has them, so the cost panel can show measured GPU time.
///
/// Without `vsync` frames are presented as fast as they are made (for measuring).
pub(crate) fn wgpu_configuration(vsync: bool) -> egui_wgpu::WgpuConfiguration {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    // The adapter as headless devices choose it (`render::gpu::pick_adapter`: the capabilities
    // the relighter needs, WGPU_ADAPTER_NAME, GPUs before software), among those that can present
    // to the window; eframe's own choice could land on an OpenGL adapter without texture view
    // formats, on which building the relighter fails.
    let backends = setup.instance_descriptor.backends;
    setup.native_adapter_selector = Some(Arc::new(move |adapters, surface| {
        render::gpu::pick_adapter(
            adapters,
            render::gpu::AdapterPreference::HighPerformance,
            backends,
            |a| surface.is_none_or(|s| a.is_surface_supported(s)),
        )
        .map_err(|e| e.to_string())
    }));
    setup.device_descriptor = Arc::new(|adapter: &wgpu::Adapter| {
        // Float atomics: pass 1's splat adds natively instead of in a compare-exchange loop
        // (as `render::Gpu` asks for them).
        let wanted = wgpu::Features::TIMESTAMP_QUERY
            | wgpu::Features::SHADER_FLOAT32_ATOMIC
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES;
        wgpu::DeviceDescriptor {
            label: Some("relight view device"),
            required_features: adapter.features() & wanted,
            required_limits: adapter.limits(),
            ..Default::default()
        }
    });
    let mut surface = egui_wgpu::SurfaceConfig::HIGH_THROUGHPUT;
    if !vsync {
        surface.present_mode = wgpu::PresentMode::AutoNoVsync;
    }
    egui_wgpu::WgpuConfiguration {
        surface,
        wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup),
        ..Default::default()
    }
}

/// The wgpu objects eframe created, shared with the relighter.
#[derive(Clone)]
pub(crate) struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) renderer: Arc<egui::mutex::RwLock<egui_wgpu::Renderer>>,
    pub(crate) adapter: String,
}

/// A model on the GPU, ready to relight.
pub(crate) struct Shown {
    pub(crate) stats: ModelStats,
    pub(crate) blocks: Vec<compress::Block>,
    pub(crate) relighter: render::Relighter,
    pub(crate) texture: egui::TextureId,
    pub(crate) origin: String,
    /// `relighter.buffer_writes()` right after the upload.
    pub(crate) writes_after_load: u64,
    /// The block overlay at its last on-screen size.
    pub(crate) overlay: Option<super::overlay::OverlayTexture>,
}

/// What the model job hands back: the model uploaded on the job's thread.
pub(crate) struct Uploaded {
    stats: ModelStats,
    blocks: Vec<compress::Block>,
    relighter: render::Relighter,
    origin: String,
    /// The environment the model was uploaded with.
    env: Arc<render::Environment>,
}

/// Frame-rate meter over the last second of UI frames.
#[derive(Default)]
pub(crate) struct FpsMeter {
    times: std::collections::VecDeque<Instant>,
}

impl FpsMeter {
    fn tick(&mut self, now: Instant) {
        self.times.push_back(now);
        while self
            .times
            .front()
            .is_some_and(|t| now.duration_since(*t).as_secs_f64() > 1.0)
        {
            self.times.pop_front();
        }
    }

    /// Frames per second over the window, once two frames are in it.
    pub(crate) fn fps(&self) -> Option<f64> {
        let (first, last) = (self.times.front()?, self.times.back()?);
        let secs = last.duration_since(*first).as_secs_f64();
        (self.times.len() >= 2 && secs > 0.0).then(|| (self.times.len() - 1) as f64 / secs)
    }
}

/// Timing of the last relight pass.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct RelightTiming {
    pub(crate) stats: Option<render::FrameStats>,
    /// Wall time of the whole `render` call on the UI thread (encode, submit, wait), ms.
    pub(crate) wall_ms: f64,
}

/// The desktop app.
pub(crate) struct ViewerApp {
    pub(crate) gpu: Gpu,
    pub(crate) args: ViewArgs,
    pub(crate) light: LightState,
    pub(crate) env_choice: EnvChoice,
    pub(crate) env_maps: Vec<PathBuf>,
    pub(crate) env_path_text: String,
    pub(crate) env: Option<Arc<render::Environment>>,
    pub(crate) env_job: Option<Job<(EnvChoice, Arc<render::Environment>)>>,
    pub(crate) model_job: Option<Job<Uploaded>>,
    pub(crate) shown: Option<Shown>,
    pub(crate) bake_dialog: Option<BakeDialog>,
    pub(crate) open_text: String,
    pub(crate) errors: Vec<String>,
    pub(crate) show_overlay: bool,
    pub(crate) last_params: Option<render::FrameParams>,
    pub(crate) timing: RelightTiming,
    pub(crate) relights: u64,
    pub(crate) fps: FpsMeter,
    pub(crate) image_rect: Option<egui::Rect>,
    pub(crate) script: Option<Script>,
    last_frame: Option<Instant>,
}

impl ViewerApp {
    /// Creates the app on eframe's wgpu device and starts loading the model and environment.
    pub(crate) fn new(
        cc: &eframe::CreationContext<'_>,
        args: ViewArgs,
        tonemap: render::Tonemap,
        outcome: Outcome,
    ) -> anyhow::Result<Self> {
        let rs = cc
            .wgpu_render_state
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("eframe started without its wgpu renderer"))?;
        let info = rs.adapter.get_info();
        let gpu = Gpu {
            device: rs.device.clone(),
            queue: rs.queue.clone(),
            renderer: rs.renderer.clone(),
            adapter: format!("{} ({:?})", info.name, info.backend),
        };
        let light = LightState {
            yaw_deg: args.light.yaw,
            pitch_deg: args.light.pitch,
            roll_deg: args.light.roll,
            exposure_ev: args.light.exposure,
            tonemap,
            truncate: args.light.accuracy.is_some(),
            discard: args.light.accuracy.unwrap_or(0.01),
            auto_rotate: args.auto_rotate,
            speed_deg_s: args.speed,
        };
        let env_choice = EnvChoice::from_flag(
            &args.light.env,
            args.light.sun_elevation,
            args.light.sun_azimuth,
        );
        let script = args
            .screenshot
            .clone()
            .map(|path| Script::new(path, &args, outcome));
        let mut app = Self {
            gpu,
            light,
            env_path_text: match &env_choice {
                EnvChoice::File(p) => p.display().to_string(),
                EnvChoice::Sky { .. } => String::new(),
            },
            env_choice: env_choice.clone(),
            env_maps: super::light::known_envmaps(),
            env: None,
            env_job: None,
            model_job: None,
            shown: None,
            bake_dialog: None,
            open_text: args
                .model
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            errors: Vec::new(),
            show_overlay: args.overlay,
            last_params: None,
            timing: RelightTiming::default(),
            relights: 0,
            fps: FpsMeter::default(),
            image_rect: None,
            script,
            last_frame: None,
            args,
        };
        let ctx = cc.egui_ctx.clone();
        // The environment first: the model upload waits for it.
        app.start_env(&ctx, env_choice);
        match app.args.model.clone() {
            None => app.start_bake(&ctx, app.default_request(SceneRef::Default), true),
            Some(path) => app.open_path(&ctx, &path),
        }
        Ok(app)
    }

    /// The bake request the command line describes for `scene`.
    pub(crate) fn default_request(&self, scene: SceneRef) -> BakeRequest {
        let (width, height) = crate::cli::parse_res(&self.args.res).unwrap_or((128, 128));
        BakeRequest {
            scene,
            width,
            height,
            cube: self.args.cube,
            tolerance: self.args.tolerance,
            method: self.args.method.clone(),
            shadows: "auto".into(),
            glossy: "auto".into(),
            bounces: "auto".into(),
        }
    }

    /// Opens a `.relight` model, or a glTF scene (through the bake dialog).
    pub(crate) fn open_path(&mut self, ctx: &egui::Context, path: &std::path::Path) {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("gltf" | "glb") => {
                let req = self.default_request(SceneRef::File(path.to_path_buf()));
                if self.script.is_some() {
                    // A scripted run has nobody to click "bake".
                    self.start_bake(ctx, req, false);
                } else {
                    self.bake_dialog = Some(BakeDialog::from_request(&req));
                }
            }
            _ => {
                let path = path.to_path_buf();
                self.start_model_job(ctx, format!("reading {}", path.display()), move |sink| {
                    super::jobs::read_model(&path, sink)
                });
            }
        }
    }

    /// Starts a bake (or a cache read) of `req`.
    pub(crate) fn start_bake(&mut self, ctx: &egui::Context, req: BakeRequest, cache: bool) {
        let use_cache = cache && !self.args.no_cache;
        let title = format!(
            "baking {} at {}×{}, R = {}",
            req.scene.name(),
            req.width,
            req.height,
            req.cube
        );
        self.start_model_job(ctx, title, move |sink| {
            super::jobs::bake_or_cached(&req, use_cache, sink)
        });
    }

    /// Runs `load` and the GPU upload on a job thread; the current model stays on screen until
    /// the new one is ready.
    fn start_model_job(
        &mut self,
        ctx: &egui::Context,
        title: String,
        load: impl FnOnce(&super::jobs::ProgressSink) -> anyhow::Result<LoadedModel> + Send + 'static,
    ) {
        let gpu = self.gpu.clone();
        let env = self.env.clone();
        let env_choice = self.env_choice.clone();
        self.model_job = Some(Job::spawn(title, ctx, move |sink| {
            let LoadedModel { model, origin } = load(sink)?;
            sink.set("uploading to the GPU", 0, 0);
            let env = match env {
                Some(e) => e,
                None => Arc::new(env_choice.load()?),
            };
            let relighter = render::Relighter::new(&gpu.device, &gpu.queue, &model, &env)?;
            Ok(Uploaded {
                stats: ModelStats::new(&model),
                blocks: model.blocks.clone(),
                relighter,
                origin,
                env,
            })
        }));
    }

    /// Loads `choice` on a job thread.
    pub(crate) fn start_env(&mut self, ctx: &egui::Context, choice: EnvChoice) {
        self.env_choice = choice.clone();
        self.env_job = Some(Job::spawn(
            format!("loading {}", choice.label()),
            ctx,
            move |sink| {
                sink.set("loading the environment", 0, 0);
                let env = choice.load()?;
                Ok((choice, Arc::new(env)))
            },
        ));
    }

    fn poll_jobs(&mut self) {
        if let Some(result) = self.env_job.as_ref().and_then(Job::poll) {
            self.env_job = None;
            match result {
                Ok((_, env)) => {
                    if let Some(shown) = &mut self.shown
                        && let Err(e) =
                            shown
                                .relighter
                                .set_environment(&self.gpu.device, &self.gpu.queue, &env)
                    {
                        self.report_error(format!("setting the environment: {e:#}"));
                    }
                    self.env = Some(env);
                    self.last_params = None;
                }
                Err(e) => self.report_error(format!("{e:#}")),
            }
        }
        if let Some(result) = self.model_job.as_ref().and_then(Job::poll) {
            self.model_job = None;
            match result {
                Ok(up) => self.install(up),
                Err(e) => self.report_error(format!("{e:#}")),
            }
        }
    }

    /// Puts an uploaded model on screen, registering its output texture with egui.
    fn install(&mut self, up: Uploaded) {
        let Uploaded {
            stats,
            blocks,
            mut relighter,
            origin,
            env: used,
        } = up;
        // The environment may have changed while the model was loading.
        match &self.env {
            Some(env) if !Arc::ptr_eq(env, &used) => {
                if let Err(e) = relighter.set_environment(&self.gpu.device, &self.gpu.queue, env) {
                    self.report_error(format!("setting the environment: {e:#}"));
                }
            }
            Some(_) => {}
            None => self.env = Some(used),
        }
        let view = relighter
            .output_texture()
            .create_view(&wgpu::TextureViewDescriptor::default());
        let mut renderer = self.gpu.renderer.write();
        let texture = match &self.shown {
            Some(old) => {
                renderer.update_egui_texture_from_wgpu_texture(
                    &self.gpu.device,
                    &view,
                    wgpu::FilterMode::Nearest,
                    old.texture,
                );
                old.texture
            }
            None => {
                renderer.register_native_texture(&self.gpu.device, &view, wgpu::FilterMode::Nearest)
            }
        };
        drop(renderer);
        let writes_after_load = relighter.buffer_writes();
        self.shown = Some(Shown {
            stats,
            blocks,
            relighter,
            texture,
            origin,
            writes_after_load,
            overlay: None,
        });
        self.last_params = None;
    }

    /// Shows an error in the window (and fails a scripted run).
    pub(crate) fn report_error(&mut self, message: String) {
        if let Some(script) = &mut self.script {
            script.fail(&message);
        }
        self.errors.push(message);
    }

    /// Runs the relight pass if the light, exposure or accuracy changed since the last one.
    fn relight_if_changed(&mut self) {
        let Some(shown) = &mut self.shown else {
            return;
        };
        let params = self.light.frame_params();
        if self.last_params == Some(params) {
            return;
        }
        let t = Instant::now();
        let result = shown
            .relighter
            .render(&self.gpu.device, &self.gpu.queue, &params);
        let wall_ms = t.elapsed().as_secs_f64() * 1e3;
        self.last_params = Some(params);
        match result {
            Ok(stats) => {
                self.relights += 1;
                self.timing = RelightTiming {
                    stats: Some(stats),
                    wall_ms,
                };
            }
            Err(e) => self.report_error(format!("relighting: {e:#}")),
        }
    }

    /// `c/p` of the last relight pass (the accuracy slider changes it), else the model's.
    pub(crate) fn current_cost_per_pixel(&self) -> Option<f64> {
        let shown = self.shown.as_ref()?;
        Some(
            self.timing
                .stats
                .map_or(shown.stats.cost_per_pixel, |s| s.cost_per_pixel),
        )
    }

    /// The central image: the relit texture, letterboxed, with drag to turn the light and the
    /// block overlay on top.
    fn image_ui(&mut self, ui: &mut egui::Ui) {
        let Some(shown) = &mut self.shown else {
            self.image_rect = None;
            ui.centered_and_justified(|ui| match &self.model_job {
                Some(job) => ui.label(format!("{} …", job.title)),
                None => ui.label("No model. Open a .relight file or bake a scene."),
            });
            return;
        };
        let avail = ui.available_rect_before_wrap();
        let (w, h) = (shown.stats.width as f32, shown.stats.height as f32);
        let scale = (avail.width() / w).min(avail.height() / h).max(0.01);
        let ppp = ui.ctx().pixels_per_point();
        // Whole physical pixels per model pixel keep the overlay lines crisp.
        let scale = if scale * ppp >= 1.0 {
            (scale * ppp).floor() / ppp
        } else {
            scale
        };
        let size = egui::vec2(w * scale, h * scale);
        let min = avail.center() - size / 2.0;
        let min = egui::pos2((min.x * ppp).round() / ppp, (min.y * ppp).round() / ppp);
        let rect = egui::Rect::from_min_size(min, size);
        let response = ui.allocate_rect(rect, egui::Sense::drag());
        let painter = ui.painter_at(rect);
        painter.image(
            shown.texture,
            rect,
            egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
            egui::Color32::WHITE,
        );
        if self.show_overlay {
            super::overlay::draw_blocks(
                ui,
                &painter,
                rect,
                &shown.stats,
                &shown.blocks,
                &mut shown.overlay,
            );
        }
        if response.dragged() {
            let d = response.drag_delta();
            self.light.drag(d.x, d.y);
        }
        let response = if self.script.is_none() {
            response.on_hover_text("drag to turn the light")
        } else {
            response
        };
        if response.dragged() {
            ui.ctx().set_cursor_icon(egui::CursorIcon::Grabbing);
        }
        self.image_rect = Some(rect);
    }
}

impl eframe::App for ViewerApp {
    fn raw_input_hook(&mut self, _ctx: &egui::Context, raw_input: &mut egui::RawInput) {
        if let Some(script) = &mut self.script {
            script.inject(raw_input, self.image_rect);
        }
    }

    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        let now = Instant::now();
        let dt = self
            .last_frame
            .map_or(0.0, |t| now.duration_since(t).as_secs_f32().min(0.25));
        self.last_frame = Some(now);
        self.fps.tick(now);
        self.poll_jobs();
        self.light.tick(dt);

        self.top_bar(ui);
        self.bake_dialog_window(&ctx);
        egui::Panel::left("light")
            .resizable(true)
            .default_size(270.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.light_panel(ui));
            });
        egui::Panel::right("cost")
            .resizable(true)
            .default_size(300.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.cost_panel(ui));
            });
        if self.shown.is_some() {
            egui::Panel::bottom("subdivision")
                .resizable(true)
                .default_size(160.0)
                .show(ui, |ui| self.subdivision_panel(ui));
        }
        egui::CentralPanel::default().show(ui, |ui| self.image_ui(ui));

        self.relight_if_changed();

        if let Some(script) = &mut self.script {
            let shown = self.shown.as_ref();
            script.step(
                &ctx,
                super::script::FrameInfo {
                    ready: shown.is_some() && self.env.is_some(),
                    yaw_deg: self.light.yaw_deg,
                    buffer_writes: shown.map(|s| s.relighter.buffer_writes()),
                    bytes_written: shown.map(|s| s.relighter.bytes_written()),
                    writes_after_load: shown.map(|s| s.writes_after_load),
                    relights: self.relights,
                    image_rect: self.image_rect,
                    pixels_per_point: ctx.pixels_per_point(),
                    overlay: self.show_overlay,
                    stats: shown.map(|s| &s.stats),
                    timing: self.timing,
                    adapter: &self.gpu.adapter,
                },
            );
        }
        if self.light.auto_rotate
            || self.model_job.is_some()
            || self.env_job.is_some()
            || self.script.is_some()
        {
            ctx.request_repaint();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn fps_counts_frames_over_the_last_second() {
        let mut m = FpsMeter::default();
        let t0 = Instant::now();
        assert_eq!(m.fps(), None);
        m.tick(t0);
        assert_eq!(m.fps(), None);
        for k in 1..=10 {
            m.tick(t0 + Duration::from_millis(50 * k));
        }
        let f = m.fps().expect("fps");
        assert!((f - 20.0).abs() < 1e-6, "{f}");
        // Frames older than a second drop out.
        m.tick(t0 + Duration::from_millis(2000));
        assert_eq!(m.fps(), None);
        m.tick(t0 + Duration::from_millis(2100));
        assert!((m.fps().expect("fps") - 10.0).abs() < 1e-6);
    }
}
