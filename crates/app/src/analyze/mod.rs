//! `relight analyze`: what accuracy costs in time (the sweep of tolerances × methods against the
//! uncompressed product), and the paper's analysis figures (Mahajan et al. 2007, Figs. 4–7, 9)
//! reproduced on the model's own scene or, for the theory of §2, on its model lobes. Every plot
//! is a PNG with a CSV beside it, listed in `index.html`; `summary.json` holds the headline
//! numbers.

mod accuracy;
mod compression;
mod dimensionality;
mod figure;
mod flatland;
mod patch_cost;
mod plot;
mod resolution;
mod sphere;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use serde_json::{Value, json};

use crate::pipeline::progress_bar;

/// Largest model re-baked without `--force`: image pixels and cube resolution.
const MAX_PIXELS: usize = 128 * 128;
const MAX_CUBE: usize = 16;

/// `relight analyze`.
#[derive(Args, Debug)]
pub(crate) struct AnalyzeArgs {
    /// Model file (from `relight bake`): its scene is re-baked uncompressed at its settings.
    pub(crate) model: PathBuf,
    /// Output directory for the PNGs, CSVs, index.html and summary.json.
    #[arg(short, long, default_value = "analysis")]
    pub(crate) output: PathBuf,
    /// A smaller sweep (2 tolerances, 5 methods, one environment, 2 resolutions) for tests.
    #[arg(long)]
    pub(crate) quick: bool,
    /// Which analyses to run, comma-separated (default: all).
    #[arg(long, value_delimiter = ',', value_enum)]
    pub(crate) parts: Vec<Part>,
    /// Methods of the accuracy sweep, comma-separated, e.g. global,blocks:8,cpca:400,adaptive,
    /// image-adaptive (default: global, blocks of 4, 8, 16, CPCA at three cluster counts,
    /// adaptive and image-adaptive).
    #[arg(long, value_delimiter = ',')]
    pub(crate) methods: Vec<String>,
    /// Tolerances on ‖T − T̃‖/‖T‖ swept for the methods other than image-adaptive
    /// (default 0.05,0.02,0.01,0.005,0.002).
    #[arg(long, value_delimiter = ',')]
    pub(crate) tolerances: Vec<f64>,
    /// Image-error tolerances swept for image-adaptive (default 0.2,0.1,0.05,0.02).
    #[arg(long, value_delimiter = ',')]
    pub(crate) image_tolerances: Vec<f64>,
    /// Environment maps to average the image error over (default: up to three of the maps
    /// `crate::envmaps` finds, or the built-in sky when none is found).
    #[arg(long, value_delimiter = ',')]
    pub(crate) envs: Vec<PathBuf>,
    /// Image sides of the cost-versus-resolution study (Fig. 9c), comma-separated, e.g.
    /// 64,128,256,512 (default 64,128,256; 32,64 with --quick); each is re-baked.
    #[arg(long, value_delimiter = ',')]
    pub(crate) resolutions: Vec<usize>,
    /// Cube resolution R of the study's re-bakes (default: the model's R, at most 8).
    #[arg(long)]
    pub(crate) scaling_cube: Option<usize>,
    /// Analyse models larger than 128² pixels or a cube above R = 16, or study resolutions
    /// above 512.
    #[arg(long)]
    pub(crate) force: bool,
    /// Time frames with the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub(crate) cpu: bool,
    /// No progress output.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

/// One analysis of `relight analyze`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Part {
    /// Image error versus frame time and model cost, with the Pareto fronts.
    Accuracy,
    /// Fig. 9a, b: cost versus patch size.
    PatchCost,
    /// Fig. 9c–e: cost versus resolution (re-bakes the scene at each side).
    Resolution,
    /// Figs. 5, 7: dimensionality versus patch area.
    Dimensionality,
    /// Figs. 4–6: the flatland and sphere theory (no scene).
    Theory,
}

/// What the analysis runs on: the re-baked scene and its uncompressed T.
pub(crate) struct Scene {
    pub(crate) scene: bake::Scene,
    pub(crate) settings: bake::BakeSettings,
    pub(crate) dense: compress::DenseSource,
    pub(crate) albedo: Vec<[f32; 3]>,
    pub(crate) normal: Vec<[f32; 3]>,
}

fn meta_settings(meta: &Value, model: &compress::Model) -> anyhow::Result<bake::BakeSettings> {
    let s = &meta["settings"];
    let u = |k: &str, d: u64| s[k].as_u64().unwrap_or(d);
    let t = |k: &str| s[k].as_str().unwrap_or("auto").to_string();
    Ok(bake::BakeSettings {
        width: u("width", model.width as u64) as u32,
        height: u("height", model.height as u64) as u32,
        cube: u("cube", model.cube as u64) as usize,
        texel_samples: u("texel_samples", 1) as u32,
        camera_samples: u("camera_samples", 1) as u32,
        shadows: t("shadows").parse()?,
        glossy: t("glossy").parse()?,
        // The bake resolved `auto` by its method and tolerance; re-bake the same effects.
        bounces: crate::bake_cmd::follow_tolerance(
            t("bounces").parse()?,
            meta["report"]["method"].as_str().unwrap_or(""),
            meta["report"]["tolerance"].as_f64().unwrap_or(0.0),
        ),
        camera: bake::CameraOverride::default(),
    })
}

pub(crate) fn load_scene(name: &str) -> anyhow::Result<bake::Scene> {
    if name == "default" {
        Ok(bake::default_scene())
    } else {
        bake::load_scene(Path::new(name)).with_context(|| format!("loading scene {name}"))
    }
}

/// Traces the whole uncompressed T of `scene` at `settings` into memory.
pub(crate) fn trace(
    scene: &bake::Scene,
    settings: &bake::BakeSettings,
    quiet: bool,
) -> anyhow::Result<(compress::DenseSource, bake::Baker)> {
    let baker = bake::Baker::new(scene, settings).context("preparing the bake")?;
    let g = baker.gbuffer();
    let pixels = g.width as usize * g.height as usize;
    let lights = baker.cubemap().lights();
    let mut t = vec![0f32; pixels * lights];
    let all: Vec<u32> = (0..pixels as u32).collect();
    let bar = progress_bar(
        quiet,
        &format!("tracing {}x{}", g.width, g.height),
        pixels as u64,
    );
    for (chunk, out) in all.chunks(1024).zip(t.chunks_mut(1024 * lights)) {
        baker.rows(chunk, out)?;
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    let dense = compress::DenseSource {
        width: g.width as usize,
        height: g.height as usize,
        lights,
        t,
        mask: g.mask.iter().map(|&m| m != 0).collect(),
    };
    Ok((dense, baker))
}

fn default_envs(quick: bool) -> Vec<PathBuf> {
    let preferred = [
        "potsdamer_platz_1k.hdr",
        "studio_small_03_1k.hdr",
        "spiaggia_di_mondello_1k.hdr",
    ];
    let mut maps = crate::envmaps::or_sky();
    maps.sort_by_key(|p| {
        preferred
            .iter()
            .position(|n| p.ends_with(n))
            .unwrap_or(preferred.len())
    });
    maps.truncate(if quick { 1 } else { 3 });
    maps
}

/// One lighting condition the image error is averaged over.
pub(crate) struct Lighting {
    pub(crate) name: String,
    pub(crate) env: render::Environment,
    pub(crate) yaw_deg: f32,
}

pub(crate) fn run(args: &AnalyzeArgs) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    let model = compress::Model::read(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?;
    let meta: Value = serde_json::from_str(&model.meta_json).unwrap_or(Value::Null);
    let Some(scene_name) = meta["scene"].as_str() else {
        bail!(
            "{} does not record the scene it was baked from (meta_json has no \"scene\"): \
             analyze needs to re-bake it",
            args.model.display()
        );
    };
    let settings = meta_settings(&meta, &model)?;
    let pixels = settings.width as usize * settings.height as usize;
    if !args.force && (pixels > MAX_PIXELS || settings.cube > MAX_CUBE) {
        bail!(
            "the model is {}×{} pixels with a cube of R = {}: analyze re-bakes and holds the \
             uncompressed T and runs dozens of compressions, which is meant for models up to \
             128×128 and R = 16 (pass --force to run it anyway, expect a long wait)",
            settings.width,
            settings.height,
            settings.cube
        );
    }
    for m in &args.methods {
        m.parse::<compress::Method>()
            .with_context(|| format!("--methods {m}"))?;
    }
    let run_part = |p: Part| args.parts.is_empty() || args.parts.contains(&p);
    for t in args.tolerances.iter().chain(&args.image_tolerances) {
        if !(*t > 0.0 && *t < 1.0) {
            bail!("tolerance {t}: expected a number between 0 and 1, exclusive");
        }
    }
    let study = resolution::study_resolutions(&args.resolutions, args.quick);
    if let Some(&r) = study.iter().find(|&&r| {
        r < resolution::MIN_STUDY_SIDE || (!args.force && r > resolution::MAX_STUDY_SIDE)
    }) {
        bail!(
            "--resolutions {r}: the cost-versus-resolution study re-bakes each side, which is \
             meant for sides from {} to {} (pass --force for larger ones)",
            resolution::MIN_STUDY_SIDE,
            resolution::MAX_STUDY_SIDE
        );
    }
    let study_cube = resolution::study_cube(args.scaling_cube, settings.cube);
    if study_cube == 0 || (!args.force && study_cube > MAX_CUBE) {
        bail!("--scaling-cube {study_cube}: expected 1 to {MAX_CUBE} (--force for more)");
    }
    if args.output.exists() && !args.output.is_dir() {
        bail!(
            "output {} exists and is not a folder",
            args.output.display()
        );
    }
    let say = |m: String| {
        if !args.quiet {
            eprintln!("[{:6.1} s] {m}", t0.elapsed().as_secs_f64());
        }
    };

    say(format!(
        "re-baking {scene_name} at {}×{}, R = {}",
        settings.width, settings.height, settings.cube
    ));
    let scene = load_scene(scene_name)?;
    let (dense, baker) = trace(&scene, &settings, args.quiet)?;
    let g = baker.gbuffer();
    let mismatch = g
        .mask
        .iter()
        .zip(&model.mask)
        .filter(|(a, b)| (**a != 0) != (**b != 0))
        .count();
    if mismatch > 0 && !args.quiet {
        eprintln!(
            "warning: the re-baked image differs from the model in {mismatch} pixels \
             (a camera override is not recorded in the model); the analysis uses the re-bake"
        );
    }
    let sc = Scene {
        albedo: g.albedo.clone(),
        normal: g.normal.clone(),
        scene,
        settings,
        dense,
    };
    drop(baker);

    let env_paths = if args.envs.is_empty() {
        default_envs(args.quick)
    } else {
        args.envs.clone()
    };
    // Env cubes of 4 R texels per edge (16 env texels per light texel, as the render bench):
    // pass 1 splats every env texel each frame, and at the default 128 per edge it would
    // dominate the timed frames of these small-R models. The references use the same light.
    let env_res = (4 * sc.settings.cube).clamp(4, render::DEFAULT_ENV_RES);
    let mut envs = Vec::new();
    for p in &env_paths {
        let env = render::read_env_image(p)
            .and_then(|img| render::Environment::from_image(&img, env_res, p))
            .with_context(|| format!("loading environment {}", p.display()))?;
        envs.push((
            p.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("env")
                .to_string(),
            env,
        ));
    }
    if envs.is_empty() {
        envs.push((
            "sky".to_string(),
            render::env::sky_environment_with_res(&render::SkyParams::default(), env_res),
        ));
    }
    let mut lighting = Vec::new();
    for (name, env) in envs {
        for yaw in [0.0f32, 120.0] {
            lighting.push(Lighting {
                name: format!("{name}@{yaw}"),
                env: env.clone(),
                yaw_deg: yaw,
            });
        }
    }

    // Created once every input has loaded, so that a bad one leaves no empty folder.
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let out = &args.output;
    let mut summary = json!({
        "scene": scene_name,
        "width": sc.settings.width, "height": sc.settings.height, "cube": sc.settings.cube,
        "lights": sc.dense.lights,
        "lighting": lighting.iter().map(|l| l.name.clone()).collect::<Vec<_>>(),
        "quick": args.quick,
    });
    let mut figures: Vec<(String, String)> = Vec::new();

    if run_part(Part::Accuracy) {
        say("accuracy versus time sweep".into());
        accuracy::accuracy(&sc, &lighting, args, out, &mut summary, &mut figures, &say)?;
    }
    if run_part(Part::PatchCost) {
        say("cost versus patch size".into());
        patch_cost::cost_vs_patch(&sc, args, out, &mut summary, &mut figures)?;
    }
    if run_part(Part::Resolution) {
        say(format!(
            "cost versus resolution at {} (R = {study_cube})",
            study
                .iter()
                .map(|r| format!("{r}²"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
        resolution::cost_vs_resolution(&sc, args, out, &mut summary, &mut figures, &say)?;
    }
    if run_part(Part::Dimensionality) {
        say("dimensionality versus patch area".into());
        dimensionality::dimensionality(&sc, out, &mut summary, &mut figures)?;
    }
    if run_part(Part::Theory) {
        say("flatland".into());
        flatland::flatland(out, &mut summary, &mut figures)?;
        say("sphere".into());
        sphere::sphere(out, &mut summary, &mut figures)?;
    }

    summary["seconds"] = json!(t0.elapsed().as_secs_f64());
    compress::atomic::write_bytes(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    write_index(out, scene_name, &sc, &figures)?;
    say(format!("wrote {}", out.join("index.html").display()));
    Ok(())
}

fn write_index(
    out: &Path,
    scene: &str,
    sc: &Scene,
    figures: &[(String, String)],
) -> anyhow::Result<()> {
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let mut h = String::from(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>relight analyze</title>\n\
         <style>body{font-family:sans-serif;max-width:1500px;margin:auto}\
         figure{display:inline-block;margin:8px;width:720px;vertical-align:top}\
         img{width:720px}</style></head><body>\n",
    );
    h.push_str(&format!(
        "<h1>relight analyze: {}</h1>\n<p>{}×{} pixels, cube R = {} ({} lights). \
         Numbers in <a href=\"summary.json\">summary.json</a>.</p>\n",
        esc(scene),
        sc.settings.width,
        sc.settings.height,
        sc.settings.cube,
        sc.dense.lights
    ));
    for (stem, caption) in figures {
        h.push_str(&format!(
            "<figure><img src=\"{stem}.png\" alt=\"{stem}\"><figcaption>{} \
             (<a href=\"{stem}.csv\">csv</a>)</figcaption></figure>\n",
            esc(caption)
        ));
    }
    h.push_str("</body></html>\n");
    compress::atomic::write_bytes(&out.join("index.html"), h.as_bytes())?;
    Ok(())
}
