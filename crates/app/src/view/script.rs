//! The scripted run behind `--screenshot OUT --frames N`: wait for the model, render N frames
//! in the real window (optionally dragging across the image with injected pointer events),
//! save the window, write the counters to `--stats-json` and close.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, bail};
use eframe::egui;
use serde_json::json;

use super::ViewArgs;
use super::app::RelightTiming;
use super::stats::ModelStats;

/// Frame (counted from the first frame with the model on screen) at which the simulated drag
/// starts, once the panels have settled their sizes; the pointer is pressed one frame later,
/// moved for [`DRAG_MOVES`] frames, released.
const DRAG_START: u32 = 4;
/// Frames the pointer moves while pressed.
const DRAG_MOVES: u32 = 4;
/// Points moved per frame of the drag.
const DRAG_STEP: f32 = 12.0;
/// Frames after the release until the counters are read again.
const DRAG_SETTLE: u32 = 2;

/// What the scripted run leaves for [`super::run`] to report after the window has closed.
#[derive(Clone, Default)]
pub(crate) struct Outcome(Arc<Mutex<OutcomeInner>>);

#[derive(Default)]
struct OutcomeInner {
    error: Option<String>,
    saved: bool,
    stats: Option<serde_json::Value>,
}

impl Outcome {
    fn lock(&self) -> std::sync::MutexGuard<'_, OutcomeInner> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Turns the run's outcome into the command's result, writing `--stats-json`.
    pub(crate) fn finish(&self, args: &ViewArgs) -> anyhow::Result<()> {
        let inner = self.lock();
        if let Some(e) = &inner.error {
            bail!("{e}");
        }
        let Some(shot) = &args.screenshot else {
            return Ok(());
        };
        if !inner.saved {
            bail!("the window closed before {} was saved", shot.display());
        }
        if let (Some(path), Some(stats)) = (&args.stats_json, &inner.stats) {
            compress::atomic::write_bytes(path, serde_json::to_string_pretty(stats)?.as_bytes())?;
        }
        eprintln!("wrote {}", shot.display());
        Ok(())
    }
}

/// What the app tells the script each frame.
pub(crate) struct FrameInfo<'a> {
    /// Model and environment are on the GPU.
    pub(crate) ready: bool,
    pub(crate) yaw_deg: f32,
    pub(crate) buffer_writes: Option<u64>,
    pub(crate) bytes_written: Option<u64>,
    pub(crate) writes_after_load: Option<u64>,
    pub(crate) relights: u64,
    pub(crate) image_rect: Option<egui::Rect>,
    pub(crate) pixels_per_point: f32,
    pub(crate) overlay: bool,
    pub(crate) stats: Option<&'a ModelStats>,
    pub(crate) timing: RelightTiming,
    pub(crate) adapter: &'a str,
}

/// Counters read at one moment of the drag.
#[derive(Clone, Copy, Debug)]
struct Snapshot {
    writes: u64,
    bytes: u64,
    yaw_deg: f32,
    relights: u64,
}

/// The scripted run's state.
pub(crate) struct Script {
    path: PathBuf,
    frames: u32,
    simulate_drag: bool,
    outcome: Outcome,
    /// Frames since the model came on screen.
    frame: u32,
    t_ready: Option<Instant>,
    drag_before: Option<Snapshot>,
    drag_after: Option<Snapshot>,
    /// Where the drag starts: the image centre at [`DRAG_START`].
    drag_anchor: Option<egui::Pos2>,
    events: Vec<egui::Event>,
    shot: Arc<Mutex<Option<Arc<egui::ColorImage>>>>,
    requested: bool,
    finished: bool,
}

impl Script {
    pub(crate) fn new(path: PathBuf, args: &ViewArgs, outcome: Outcome) -> Self {
        let drag_frames = DRAG_START + DRAG_MOVES + 2 + DRAG_SETTLE + 1;
        let frames = if args.simulate_drag {
            args.frames.max(drag_frames)
        } else {
            args.frames.max(1)
        };
        Self {
            path,
            frames,
            simulate_drag: args.simulate_drag,
            outcome,
            frame: 0,
            t_ready: None,
            drag_before: None,
            drag_after: None,
            drag_anchor: None,
            events: Vec::new(),
            shot: Arc::default(),
            requested: false,
            finished: false,
        }
    }

    /// Records a failure; the run closes the window on its next frame.
    pub(crate) fn fail(&mut self, message: &str) {
        let mut o = self.outcome.lock();
        if o.error.is_none() {
            o.error = Some(message.to_string());
        }
    }

    /// Adds the pointer events planned for this frame to egui's input.
    pub(crate) fn inject(&mut self, raw: &mut egui::RawInput, _image: Option<egui::Rect>) {
        raw.events.append(&mut self.events);
    }

    /// Advances the script by one frame.
    pub(crate) fn step(&mut self, ctx: &egui::Context, info: FrameInfo<'_>) {
        if self.finished {
            return;
        }
        if self.outcome.lock().error.is_some() {
            self.finished = true;
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            return;
        }
        if !info.ready {
            return;
        }
        self.frame += 1;
        if self.frame == 1 {
            self.t_ready = Some(Instant::now());
        }
        if self.simulate_drag {
            self.plan_drag(&info);
        }
        if !self.requested && self.frame >= self.frames {
            self.requested = true;
            self.outcome.lock().stats = Some(self.stats_json(&info));
            let slot = self.shot.clone();
            let repaint = ctx.clone();
            ctx.send_viewport_cmd(egui::ViewportCommand::Screenshot(
                egui::ScreenshotCallback::new(move |image| {
                    *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(image);
                    repaint.request_repaint();
                }),
            ));
            return;
        }
        let image = self.shot.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(image) = image {
            self.finished = true;
            match save_image(&self.path, &image) {
                Ok(()) => self.outcome.lock().saved = true,
                Err(e) => self.fail(&format!("{e:#}")),
            }
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }

    /// Queues the pointer events of the drag for the next frame and reads the counters
    /// before and after it.
    fn plan_drag(&mut self, info: &FrameInfo<'_>) {
        let Some(rect) = info.image_rect else {
            return;
        };
        let snapshot = || Snapshot {
            writes: info.buffer_writes.unwrap_or(0),
            bytes: info.bytes_written.unwrap_or(0),
            yaw_deg: info.yaw_deg,
            relights: info.relights,
        };
        let k = self.frame;
        if k < DRAG_START {
            return;
        }
        let c = *self.drag_anchor.get_or_insert(rect.center());
        let press = DRAG_START + 1;
        let release = press + DRAG_MOVES + 1;
        let pointer = |pos: egui::Pos2, pressed: bool| egui::Event::PointerButton {
            pos,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: egui::Modifiers::NONE,
        };
        let at = |i: u32| c + egui::vec2(DRAG_STEP * i as f32, 0.0);
        if k == DRAG_START {
            self.drag_before = Some(snapshot());
            self.events.push(egui::Event::PointerMoved(c));
        } else if k == press {
            self.events.push(pointer(c, true));
        } else if k > press && k < release {
            self.events.push(egui::Event::PointerMoved(at(k - press)));
        } else if k == release {
            self.events.push(pointer(at(DRAG_MOVES), false));
        } else if k == release + DRAG_SETTLE {
            self.drag_after = Some(snapshot());
        }
    }

    fn stats_json(&self, info: &FrameInfo<'_>) -> serde_json::Value {
        let secs = self.t_ready.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let fps = if self.frame > 1 && secs > 0.0 {
            (self.frame - 1) as f64 / secs
        } else {
            0.0
        };
        let ppp = info.pixels_per_point;
        let rect_px = info.image_rect.map(|r| {
            [
                (r.min.x * ppp).round(),
                (r.min.y * ppp).round(),
                (r.max.x * ppp).round(),
                (r.max.y * ppp).round(),
            ]
        });
        let snap = |s: Option<Snapshot>| {
            s.map(|s| {
                json!({
                    "buffer_writes": s.writes,
                    "bytes_written": s.bytes,
                    "yaw_deg": s.yaw_deg,
                    "relights": s.relights,
                })
            })
        };
        let stats = info.stats;
        json!({
            "frames": self.frame,
            "seconds": secs,
            "fps": fps,
            "relights": info.relights,
            "yaw_deg": info.yaw_deg,
            "relight_wall_ms": info.timing.wall_ms,
            "gpu_ms": info.timing.stats.and_then(|s| s.gpu_ms),
            "relight_submit_ms": info.timing.stats.map(|s| s.wall_ms),
            "cost_per_pixel": info.timing.stats.map(|s| s.cost_per_pixel),
            "adapter": info.adapter,
            "width": stats.map(|s| s.width),
            "height": stats.map(|s| s.height),
            "blocks": stats.map(|s| s.blocks),
            "model_factor_bytes": stats.map(|s| s.factor_bytes),
            "overlay": info.overlay,
            "overlay_colors": super::stats::PALETTE,
            "pixels_per_point": ppp,
            "image_rect_px": rect_px,
            "buffer_writes": info.buffer_writes,
            "bytes_written": info.bytes_written,
            "buffer_writes_after_load": info.writes_after_load,
            "drag": {
                "before": snap(self.drag_before),
                "after": snap(self.drag_after),
            },
        })
    }
}

/// Saves the window: `.ppm` (binary P6, read by the test without an image crate) or `.png`.
pub(crate) fn save_image(path: &Path, image: &egui::ColorImage) -> anyhow::Result<()> {
    let [w, h] = image.size;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("ppm") => {
            let mut bytes = format!("P6\n{w} {h}\n255\n").into_bytes();
            bytes.reserve(w * h * 3);
            for p in &image.pixels {
                bytes.extend_from_slice(&[p.r(), p.g(), p.b()]);
            }
            Ok(compress::atomic::write_bytes(path, &bytes)?)
        }
        Some("png") => {
            let rgba: Vec<u8> = image
                .pixels
                .iter()
                .flat_map(|p| [p.r(), p.g(), p.b(), 255])
                .collect();
            render::save_png(path, w as u32, h as u32, &rgba)
                .with_context(|| format!("writing {}", path.display()))
        }
        _ => bail!("screenshot {} must end in .png or .ppm", path.display()),
    }
}
