//! Work that must not run on the UI thread: baking a scene (with progress), reading a model or
//! an environment map, and uploading a model to the GPU. Each runs as a [`Job`] on its own
//! thread and hands its result back through a channel the UI polls once per frame.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use eframe::egui;
use serde_json::json;

/// Rows per light in the random sample the global basis of a bake started here is fitted to.
const SAMPLE_ROWS_PER_LIGHT: usize = 6;
/// Cap on that sample: its f64 SVD grows with rows × lights².
const MAX_SAMPLE_ROWS: usize = 16_384;

/// Progress of a job, as the window shows it.
#[derive(Clone, Debug)]
pub(crate) struct JobProgress {
    /// What the job is doing now.
    pub(crate) stage: String,
    /// Units done in this stage.
    pub(crate) done: usize,
    /// Units in this stage (0 = unknown).
    pub(crate) total: usize,
    /// When the job started.
    pub(crate) started: Instant,
}

impl JobProgress {
    /// Fraction done in the current stage, if known.
    pub(crate) fn fraction(&self) -> Option<f32> {
        (self.total > 0).then(|| (self.done as f32 / self.total as f32).clamp(0.0, 1.0))
    }
}

/// Where a job reports progress; every report asks the window to repaint.
#[derive(Clone)]
pub(crate) struct ProgressSink {
    state: Arc<Mutex<JobProgress>>,
    ctx: egui::Context,
}

impl ProgressSink {
    /// Records that `done` of `total` units of `stage` are finished.
    pub(crate) fn set(&self, stage: &str, done: usize, total: usize) {
        let mut p = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if p.stage != stage {
            p.stage = stage.to_string();
        }
        p.done = done;
        p.total = total;
        drop(p);
        self.ctx.request_repaint();
    }
}

/// A background job producing a `T`.
pub(crate) struct Job<T> {
    /// What the job is, for the window ("baking the default scene").
    pub(crate) title: String,
    rx: mpsc::Receiver<anyhow::Result<T>>,
    progress: Arc<Mutex<JobProgress>>,
}

impl<T: Send + 'static> Job<T> {
    /// Starts `work` on a new thread.
    pub(crate) fn spawn(
        title: impl Into<String>,
        ctx: &egui::Context,
        work: impl FnOnce(&ProgressSink) -> anyhow::Result<T> + Send + 'static,
    ) -> Self {
        let progress = Arc::new(Mutex::new(JobProgress {
            stage: "starting".to_string(),
            done: 0,
            total: 0,
            started: Instant::now(),
        }));
        let sink = ProgressSink {
            state: progress.clone(),
            ctx: ctx.clone(),
        };
        let (tx, rx) = mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("relight-job".to_string())
            .spawn(move || {
                let result = work(&sink);
                // The window may have closed; then nobody needs the result.
                let _ = tx.send(result);
                sink.ctx.request_repaint();
            });
        let rx = match spawned {
            Ok(_) => rx,
            Err(e) => {
                let (tx, rx) = mpsc::channel();
                let _ = tx.send(Err(anyhow::anyhow!("cannot start a thread: {e}")));
                rx
            }
        };
        Self {
            title: title.into(),
            rx,
            progress,
        }
    }

    /// The result, once the job has finished.
    pub(crate) fn poll(&self) -> Option<anyhow::Result<T>> {
        match self.rx.try_recv() {
            Ok(r) => Some(r),
            Err(mpsc::TryRecvError::Empty) => None,
            Err(mpsc::TryRecvError::Disconnected) => Some(Err(anyhow::anyhow!(
                "{} stopped without a result (it panicked)",
                self.title
            ))),
        }
    }

    /// A copy of the current progress.
    pub(crate) fn progress(&self) -> JobProgress {
        self.progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// Which scene a bake starts from.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum SceneRef {
    /// The built-in default scene.
    Default,
    /// A .gltf / .glb file.
    File(PathBuf),
}

impl SceneRef {
    /// Name stored in the model's metadata (as `relight bake` stores it).
    pub(crate) fn name(&self) -> String {
        match self {
            Self::Default => "default".to_string(),
            Self::File(p) => p.display().to_string(),
        }
    }
}

/// What the bake dialog asks for.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct BakeRequest {
    /// Scene to bake.
    pub(crate) scene: SceneRef,
    /// Image width.
    pub(crate) width: u32,
    /// Image height.
    pub(crate) height: u32,
    /// Cubemap resolution R.
    pub(crate) cube: usize,
    /// Tolerance ε.
    pub(crate) tolerance: f64,
    /// Compression method (`adaptive`, `global`, `blocks:B`, `cpca:K`, `cpca-adaptive`).
    pub(crate) method: String,
    /// Shadows: auto | on | off.
    pub(crate) shadows: String,
    /// Glossy lobe: auto | on | off.
    pub(crate) glossy: String,
    /// Bounces: auto | 0 | 1 | 2.
    pub(crate) bounces: String,
}

impl BakeRequest {
    /// The bake crate's settings for this request.
    pub(crate) fn settings(&self) -> anyhow::Result<bake::BakeSettings> {
        Ok(bake::BakeSettings {
            width: self.width,
            height: self.height,
            cube: self.cube,
            shadows: self.shadows.parse().map_err(anyhow::Error::msg)?,
            glossy: self.glossy.parse().map_err(anyhow::Error::msg)?,
            bounces: self.bounces.parse().map_err(anyhow::Error::msg)?,
            ..Default::default()
        })
    }

    /// Cache file of this request (only the default scene is cached: a file may change).
    pub(crate) fn cache_path(&self) -> Option<PathBuf> {
        if self.scene != SceneRef::Default {
            return None;
        }
        let key = format!(
            "{} rows/l {SAMPLE_ROWS_PER_LIGHT} {}x{} R{} eps{} {} {} {} {}",
            env!("CARGO_PKG_VERSION"),
            self.width,
            self.height,
            self.cube,
            self.tolerance,
            self.method,
            self.shadows,
            self.glossy,
            self.bounces
        );
        Some(cache_dir()?.join(format!(
            "default-{}x{}-r{}-{:016x}.relight",
            self.width,
            self.height,
            self.cube,
            fnv1a(key.as_bytes())
        )))
    }
}

/// `$XDG_CACHE_HOME/relight`, else `$HOME/.cache/relight`.
pub(crate) fn cache_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("relight"))
}

/// 64-bit FNV-1a: a cache key that is stable across builds (unlike `DefaultHasher`).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// A model that is ready to show, with where it came from.
pub(crate) struct LoadedModel {
    /// The model.
    pub(crate) model: compress::Model,
    /// "read from …", "baked in 3.1 s", "cache …".
    pub(crate) origin: String,
}

/// Reads a `.relight` file.
pub(crate) fn read_model(path: &Path, sink: &ProgressSink) -> anyhow::Result<LoadedModel> {
    sink.set("reading", 0, 0);
    let t = Instant::now();
    let model =
        compress::Model::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(LoadedModel {
        model,
        origin: format!(
            "{} (read in {:.2} s)",
            path.display(),
            t.elapsed().as_secs_f64()
        ),
    })
}

/// Loads the request from the cache if it is there (and `use_cache`), else bakes it (and stores
/// the default scene's bake in the cache).
pub(crate) fn bake_or_cached(
    req: &BakeRequest,
    use_cache: bool,
    sink: &ProgressSink,
) -> anyhow::Result<LoadedModel> {
    let cache = req.cache_path();
    if use_cache && let Some(path) = cache.as_ref().filter(|p| p.is_file()) {
        sink.set("reading the cache", 0, 0);
        // A stale or damaged cache file is baked again, not an error.
        if let Ok(model) = compress::Model::read(path) {
            return Ok(LoadedModel {
                model,
                origin: format!("cache {}", path.display()),
            });
        }
    }
    let t = Instant::now();
    let model = bake(req, sink)?;
    let mut origin = format!("baked in {:.1} s", t.elapsed().as_secs_f64());
    if let Some(path) = cache {
        let stored = path
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .map_err(anyhow::Error::from)
            .and_then(|()| model.write(&path).map_err(anyhow::Error::from));
        match stored {
            Ok(()) => origin.push_str(&format!(", cached as {}", path.display())),
            Err(e) => origin.push_str(&format!(", not cached ({e})")),
        }
    }
    Ok(LoadedModel { model, origin })
}

/// Bakes and compresses the request, as `relight bake` does, reporting each stage.
pub(crate) fn bake(req: &BakeRequest, sink: &ProgressSink) -> anyhow::Result<compress::Model> {
    let t_start = Instant::now();
    let settings = req.settings()?;
    let method: compress::Method = req.method.parse().map_err(anyhow::Error::msg)?;
    sink.set("loading the scene", 0, 0);
    let scene = match &req.scene {
        SceneRef::Default => bake::default_scene(),
        SceneRef::File(p) => {
            bake::load_scene(p).with_context(|| format!("loading scene {}", p.display()))?
        }
    };
    sink.set("preparing the bake", 0, 0);
    let baker = bake::Baker::new(&scene, &settings).context("preparing the bake")?;
    let t_setup = t_start.elapsed().as_secs_f64();
    let defaults = compress::CompressSettings::default();
    let cs = compress::CompressSettings {
        tolerance: req.tolerance,
        method,
        seed: 1,
        // The default 2048 rows miss glossy highlights of the default scene at 128² and R = 16
        // (the global basis then loses 23 % of ‖T‖); a few rows per light fit it.
        sample_rows: defaults
            .sample_rows
            .max((SAMPLE_ROWS_PER_LIGHT * baker.cubemap().lights()).min(MAX_SAMPLE_ROWS)),
        ..defaults
    };
    let source = crate::source::BakeSource { baker: &baker };
    let progress = |p: compress::Progress| sink.set(p.stage, p.done, p.total);
    let (mut model, report) =
        crate::pipeline::compress_by_method(&source, baker.cubemap(), &cs, &progress, None)?;
    let dims = dimensionality(&source, &model, sink);
    let g = baker.gbuffer();
    model.albedo = g.albedo.clone();
    model.normal = g.normal.clone();
    model.meta_json = json!({
        "scene": req.scene.name(),
        "settings": {
            "width": settings.width, "height": settings.height, "cube": settings.cube,
            "texel_samples": settings.texel_samples, "camera_samples": settings.camera_samples,
            "shadows": req.shadows, "glossy": req.glossy, "bounces": req.bounces, "seed": cs.seed,
            "sample_rows": cs.sample_rows,
        },
        "plan": baker.plan(),
        "effects": baker.effect_report(),
        "report": report,
        "rays": baker.rays_traced(),
        "seconds": {
            "setup": t_setup,
            "bake_and_compress": t_start.elapsed().as_secs_f64() - t_setup,
        },
        "dimensionality": dims,
        "baked_by": "relight view",
    })
    .to_string();
    Ok(model)
}

/// Energy fraction the dimensionality curves count (paper Fig. 7 uses 99.95 %).
const DIM_ENERGY: f64 = 0.9995;
/// Patch sides of the dimensionality curves.
const DIM_SIDES: [usize; 5] = [2, 4, 8, 16, 32];

/// Dimensionality of the raw transport versus patch area (paper Fig. 7) around the image
/// centre and around the centre of the block with the most bases, for the viewer's plot. The
/// rows are traced again, a few thousand of them; a failure leaves the plot to the blocks.
fn dimensionality(
    source: &dyn compress::TransportSource,
    model: &compress::Model,
    sink: &ProgressSink,
) -> serde_json::Value {
    let (w, h) = (model.width as usize, model.height as usize);
    let sides: Vec<usize> = DIM_SIDES.into_iter().filter(|&s| s <= w.min(h)).collect();
    let mut centres = vec![(w / 2, h / 2)];
    if let Some(b) = model.blocks.iter().max_by_key(|b| b.n) {
        let c = ((b.x0 + b.w / 2) as usize, (b.y0 + b.h / 2) as usize);
        if c != centres[0] {
            centres.push(c);
        }
    }
    let mut out = Vec::new();
    for (k, &c) in centres.iter().enumerate() {
        sink.set("dimensionality vs area", k, centres.len());
        if let Ok(curve) = compress::analysis::dimensionality_vs_area(source, c, &sides, DIM_ENERGY)
            && !curve.points.is_empty()
        {
            out.push(json!({"centre": [c.0, c.1], "energy": DIM_ENERGY, "curve": curve}));
        }
    }
    serde_json::Value::Array(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request() -> BakeRequest {
        BakeRequest {
            scene: SceneRef::Default,
            width: 64,
            height: 64,
            cube: 8,
            tolerance: 0.05,
            method: "adaptive".into(),
            shadows: "auto".into(),
            glossy: "auto".into(),
            bounces: "auto".into(),
        }
    }

    fn wait<T: Send + 'static>(job: &Job<T>) -> anyhow::Result<T> {
        let t = Instant::now();
        loop {
            if let Some(r) = job.poll() {
                return r;
            }
            assert!(t.elapsed().as_secs() < 10, "job did not finish");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    #[test]
    fn jobs_report_progress_results_errors_and_panics() {
        let ctx = egui::Context::default();
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let job = Job::spawn("counting", &ctx, move |sink| {
            sink.set("half way", 5, 10);
            go_rx.recv().ok();
            Ok(42)
        });
        // The job waits for `go`, so its progress is the one it reported.
        let t = Instant::now();
        while job.progress().stage != "half way" {
            assert!(t.elapsed().as_secs() < 10, "no progress reported");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(job.progress().fraction(), Some(0.5));
        assert!(job.poll().is_none());
        go_tx.send(()).expect("job alive");
        assert_eq!(wait(&job).expect("result"), 42);

        let failing: Job<()> = Job::spawn("failing", &ctx, |_| anyhow::bail!("no scene"));
        assert_eq!(wait(&failing).expect_err("error").to_string(), "no scene");

        let panicking: Job<()> = Job::spawn("panicking", &ctx, |_| panic!("boom"));
        let e = wait(&panicking).expect_err("a panic is an error");
        assert!(
            e.to_string().contains("panicking stopped without a result"),
            "{e}"
        );
    }

    #[test]
    fn fnv_matches_reference_values() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn cache_key_follows_settings_and_skips_files() {
        let a = request().cache_path().expect("a cache dir");
        let mut r = request();
        assert_eq!(r.cache_path().as_ref(), Some(&a));
        r.tolerance = 0.1;
        assert_ne!(r.cache_path().as_ref(), Some(&a));
        r.scene = SceneRef::File("x.glb".into());
        assert_eq!(r.cache_path(), None);
    }

    #[test]
    fn settings_reject_bad_toggles() {
        let mut r = request();
        assert_eq!(r.settings().expect("valid").cube, 8);
        r.shadows = "maybe".into();
        assert!(r.settings().is_err());
    }
}
