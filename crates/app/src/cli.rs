//! Command-line interface (docs/design.md §9). Every flag has a default that works.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// All-frequency relighting with locally low-dimensional light transport.
#[derive(Parser, Debug)]
#[command(name = "relight", version, about, long_about = None)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand, Debug)]
pub(crate) enum Command {
    /// Bake the light transport of a scene and compress it into a .relight model.
    Bake(BakeArgs),
    /// Print a model's header, effect plan, blocks and cost.
    Info(InfoArgs),
    /// Relight a model under an environment map (or the built-in sky) and save the image.
    Render(RenderArgs),
    /// Open the desktop relighter (no argument: the default scene, baked once and cached).
    View(crate::view::ViewArgs),
    /// Re-bake a model's scene uncompressed and plot what accuracy costs in time, with the
    /// paper's analysis figures (PNG + CSV + index.html).
    Analyze(crate::analyze::AnalyzeArgs),
}

/// `relight bake`.
#[derive(Args, Debug)]
#[command(after_help = "\
Interrupted bakes: finished work (the global basis, the μ estimate and every finished tile) is \
saved in OUTPUT.partial/ beside the output as it completes, each file written whole or not at \
all. A bake killed by Ctrl-C or a signal leaves the previous OUTPUT untouched (the model is \
written to a temporary file and renamed) and its OUTPUT.partial/ behind; the same command with \
--resume continues from it and writes a model identical, bit for bit, to an uninterrupted \
bake (only the timings in its metadata differ). --resume refuses saved work made from another \
scene file, other bake or compression settings, or another relight version. Without --resume \
an old OUTPUT.partial/ is deleted and the bake starts over. A successful bake deletes it.

Memory: a bake whose tracing and compression cannot fit in the available memory is refused \
before any work starts, with the estimate; RELIGHT_MEMORY_LIMIT (e.g. 8G) lowers the limit.")]
pub(crate) struct BakeArgs {
    /// A .gltf / .glb file, or `default` for the built-in scene.
    pub(crate) scene: String,
    /// Output model file.
    #[arg(short, long, default_value = "scene.relight")]
    pub(crate) output: PathBuf,
    /// Image width and height in pixels (square), or WxH.
    #[arg(long, default_value = "256")]
    pub(crate) res: String,
    /// Cubemap resolution R (the light domain has 6·R² texels).
    #[arg(long, default_value_t = 32)]
    pub(crate) cube: usize,
    /// Error ε the model may have. image-adaptive: the RMS over surface pixels of each pixel's
    /// relative error, |B̃ − B| / max(B, 0.1·mean B), under every probe light (suns, the sky,
    /// the bundled env maps); other methods: ‖T − T̃‖ ≤ ε‖T‖.
    #[arg(long, default_value_t = 0.05)]
    pub(crate) tolerance: f64,
    /// Energy fraction kept by the global basis (default 1 − ε²/2).
    #[arg(long)]
    pub(crate) energy: Option<f64>,
    /// Rows in the first stratified sample the global basis is fitted to (doubled while the
    /// held-out rows say the basis leaves the blocks too little of the budget; all rows when
    /// larger than the image)
    #[arg(long, default_value_t = compress::CompressSettings::default().sample_rows)]
    pub(crate) sample_rows: usize,
    /// The basis sample grows (fourfold the first time from a first sample of at most 4096
    /// rows, then doubling) while a growth moves N by more than this fraction (`inf`: stop at
    /// the first sample that leaves the blocks their budget: a faster bake, a costlier model)
    #[arg(long, default_value_t = compress::N_STABLE)]
    pub(crate) n_stable: f64,
    /// image-adaptive | adaptive | global | blocks:B | cpca:K | cpca-adaptive
    #[arg(long, default_value = "image-adaptive")]
    pub(crate) method: String,
    /// Cast shadow rays: auto (only if geometry can occlude) | on | off
    #[arg(long, default_value = "auto")]
    pub(crate) shadows: String,
    /// Evaluate the glossy (Phong) lobe: auto | on | off
    #[arg(long, default_value = "auto")]
    pub(crate) glossy: String,
    /// Interreflection bounces: auto | 0 | 1 | 2
    #[arg(long, default_value = "auto")]
    pub(crate) bounces: String,
    /// Stratified sub-texel samples per light texel (reduces shadow aliasing).
    #[arg(long, default_value_t = 1)]
    pub(crate) texel_samples: u32,
    /// Camera samples per pixel (anti-aliasing).
    #[arg(long, default_value_t = 1)]
    pub(crate) camera_samples: u32,
    /// Camera position X,Y,Z (overrides the file's camera / automatic framing).
    #[arg(long, value_parser = parse_vec3)]
    pub(crate) eye: Option<[f32; 3]>,
    /// Camera target X,Y,Z.
    #[arg(long, value_parser = parse_vec3)]
    pub(crate) target: Option<[f32; 3]>,
    /// Camera up vector X,Y,Z.
    #[arg(long, value_parser = parse_vec3)]
    pub(crate) up: Option<[f32; 3]>,
    /// Vertical field of view in degrees.
    #[arg(long)]
    pub(crate) fov: Option<f32>,
    /// Also write the uncompressed T (P × l f32, row-major, .npy) — small images only.
    #[arg(long)]
    pub(crate) raw: Option<PathBuf>,
    /// Seed of the random row sample for the global basis.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Side of the square pixel tiles that are traced, factored and checkpointed together
    /// (the quadtree's root block).
    #[arg(long, default_value_t = 64)]
    pub(crate) tile: usize,
    /// Continue an interrupted bake of the same OUTPUT from the work saved in OUTPUT.partial/
    /// (the result is identical to an uninterrupted bake); bakes from the start when there is
    /// none.
    #[arg(long, conflicts_with_all = ["raw", "no_checkpoint"])]
    pub(crate) resume: bool,
    /// Do not save finished work in OUTPUT.partial/ (an interrupted bake then starts over).
    /// Bakes with --raw never save it.
    #[arg(long)]
    pub(crate) no_checkpoint: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

/// `relight info`.
#[derive(Args, Debug)]
pub(crate) struct InfoArgs {
    /// Model file.
    pub(crate) model: PathBuf,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

/// `relight render`.
#[derive(Args, Debug)]
pub(crate) struct RenderArgs {
    /// Model file.
    pub(crate) model: PathBuf,
    /// Lighting and display.
    #[command(flatten)]
    pub(crate) light: LightArgs,
    /// Output image: .png (tone-mapped sRGB) or .exr (linear).
    #[arg(short, long, default_value = "render.png")]
    pub(crate) output: PathBuf,
    /// Evaluate with the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub(crate) cpu: bool,
    /// Uncompressed T (.npy from `bake --raw`) to measure the image error against T·L.
    #[arg(long)]
    pub(crate) reference: Option<PathBuf>,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

/// The light and how it is shown, shared by `render` and `view`.
#[derive(Args, Debug, Clone)]
pub(crate) struct LightArgs {
    /// Environment map (.exr / .hdr, lat-long or cube), or `sky` for the built-in sky.
    #[arg(long, default_value = "sky")]
    pub(crate) env: String,
    /// Turn the environment about +Y, in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub(crate) yaw: f32,
    /// Tilt the environment about +X, in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub(crate) pitch: f32,
    /// Roll the environment about +Z, in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub(crate) roll: f32,
    /// Exposure in stops.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub(crate) exposure: f32,
    /// aces | reinhard | none
    #[arg(long, default_value = "aces")]
    pub(crate) tonemap: String,
    /// Run-time truncation: the fraction of each block's squared singular values that may be
    /// dropped (0 keeps every basis; larger is faster and less accurate).
    #[arg(long)]
    pub(crate) accuracy: Option<f32>,
    /// Sun elevation of the built-in sky, degrees.
    #[arg(long, default_value_t = 35.0, allow_hyphen_values = true)]
    pub(crate) sun_elevation: f32,
    /// Sun azimuth of the built-in sky, degrees (0 = towards −Z, 90 = towards +X).
    #[arg(long, default_value_t = 30.0, allow_hyphen_values = true)]
    pub(crate) sun_azimuth: f32,
}

impl LightArgs {
    /// The frame parameters these flags ask for.
    pub(crate) fn frame_params(&self) -> anyhow::Result<render::FrameParams> {
        if let Some(a) = self.accuracy {
            anyhow::ensure!(
                (0.0..=1.0).contains(&a),
                "--accuracy must be in [0, 1] (the fraction of each block's energy that may be \
                 dropped), got {a}"
            );
        }
        Ok(render::FrameParams {
            yaw_deg: self.yaw,
            pitch_deg: self.pitch,
            roll_deg: self.roll,
            exposure_ev: self.exposure,
            tonemap: self.tonemap.parse().map_err(anyhow::Error::msg)?,
            accuracy: self.accuracy,
        })
    }
}

fn parse_vec3(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected X,Y,Z, got `{s}`"));
    }
    let mut v = [0.0f32; 3];
    for (dst, p) in v.iter_mut().zip(&parts) {
        *dst = p.parse().map_err(|_| format!("`{p}` is not a number"))?;
        if !dst.is_finite() {
            return Err(format!("`{p}` is not finite"));
        }
    }
    Ok(v)
}

/// Parses `256` or `320x240` into (width, height).
pub(crate) fn parse_res(s: &str) -> anyhow::Result<(u32, u32)> {
    let (w, h) = match s.split_once(['x', 'X']) {
        Some((w, h)) => (w.trim().parse::<u32>()?, h.trim().parse::<u32>()?),
        None => {
            let n = s.trim().parse::<u32>()?;
            (n, n)
        }
    };
    anyhow::ensure!(w > 0 && h > 0, "image size {w}×{h} has no pixels");
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolutions_parse() {
        assert_eq!(parse_res("64").unwrap(), (64, 64));
        assert_eq!(parse_res("320x240").unwrap(), (320, 240));
        assert!(parse_res("0").is_err());
        assert!(parse_res("abc").is_err());
    }

    #[test]
    fn vectors_parse() {
        assert_eq!(parse_vec3("1, 2,3").unwrap(), [1.0, 2.0, 3.0]);
        assert!(parse_vec3("1,2").is_err());
        assert!(parse_vec3("1,nan,2").is_err());
    }
}
