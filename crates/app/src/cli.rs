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
before any work starts, with the estimate; RELIGHT_MEMORY_LIMIT (e.g. 8G, 512MiB, 10MB) lowers \
the limit. A bake that fits only if its global basis is small is held to that limit and stops \
with a message if it needs more (its finished work stays in OUTPUT.partial/).

Locking: a bake holds OUTPUT.lock (its PID) while it runs, and a second bake of the same OUTPUT \
is refused; a lock left by a process that died is taken over.")]
pub(crate) struct BakeArgs {
    /// A .gltf / .glb file, or `default` for the built-in scene.
    pub(crate) scene: String,
    /// Output model file.
    #[arg(short, long, default_value = "scene.relight")]
    pub(crate) output: PathBuf,
    /// Image width and height in pixels (square), or WxH.
    #[arg(long, allow_hyphen_values = true, default_value = "256")]
    pub(crate) res: String,
    /// Cubemap resolution R (the light domain has 6·R² texels).
    #[arg(long, allow_hyphen_values = true, default_value_t = 32)]
    pub(crate) cube: usize,
    /// Error ε the model may have. image-adaptive: the RMS over surface pixels of each pixel's
    /// relative error, |B̃ − B| / max(B, 0.1·mean B), under every probe light (suns, the sky,
    /// the bundled env maps); other methods: ‖T − T̃‖ ≤ ε‖T‖.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.05)]
    pub(crate) tolerance: f64,
    /// Energy fraction kept by the global basis (default 1 − ε²/2).
    #[arg(long, allow_hyphen_values = true)]
    pub(crate) energy: Option<f64>,
    /// Rows in the first stratified sample the global basis is fitted to (doubled while the
    /// held-out rows say the basis leaves the blocks too little of the budget; all rows when
    /// larger than the image)
    #[arg(long, allow_hyphen_values = true, default_value_t = compress::CompressSettings::default().sample_rows)]
    pub(crate) sample_rows: usize,
    /// The basis sample grows (fourfold the first time from a first sample of at most 4096
    /// rows, then doubling) while a growth moves N by more than this fraction (`inf`: stop at
    /// the first sample that leaves the blocks their budget: a faster bake, a costlier model)
    #[arg(long, allow_hyphen_values = true, default_value_t = compress::N_STABLE)]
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
    #[arg(long, allow_hyphen_values = true, default_value_t = 1)]
    pub(crate) texel_samples: u32,
    /// Camera samples per pixel (anti-aliasing).
    #[arg(long, allow_hyphen_values = true, default_value_t = 1)]
    pub(crate) camera_samples: u32,
    /// Camera position X,Y,Z (overrides the file's camera / automatic framing).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) eye: Option<[f32; 3]>,
    /// Camera target X,Y,Z.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) target: Option<[f32; 3]>,
    /// Camera up vector X,Y,Z (not zero).
    #[arg(long, value_parser = parse_up, allow_hyphen_values = true)]
    pub(crate) up: Option<[f32; 3]>,
    /// Vertical field of view in degrees, in (0, 179).
    #[arg(long, allow_hyphen_values = true, value_parser = parse_fov)]
    pub(crate) fov: Option<f32>,
    /// Let a glTF's buffer and image URIs lead outside the scene file's folder (absolute
    /// paths, `../`, symbolic links). They must still name regular files.
    #[arg(long)]
    pub(crate) allow_outside_paths: bool,
    /// Also write the uncompressed T (P × l f32, row-major, .npy) — small images only.
    #[arg(long)]
    pub(crate) raw: Option<PathBuf>,
    /// Seed of the random row sample for the global basis.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Side of the square pixel tiles that are traced, factored and checkpointed together
    /// (the quadtree's root block).
    #[arg(long, allow_hyphen_values = true, default_value_t = 64)]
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
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = parse_finite)]
    pub(crate) yaw: f32,
    /// Tilt the environment about +X, in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = parse_finite)]
    pub(crate) pitch: f32,
    /// Roll the environment about +Z, in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = parse_finite)]
    pub(crate) roll: f32,
    /// Exposure in stops (PNG output; beyond ±126 stops the image saturates).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = parse_finite)]
    pub(crate) exposure: f32,
    /// aces | reinhard | none
    #[arg(long, default_value = "aces")]
    pub(crate) tonemap: String,
    /// Run-time truncation: the fraction of each block's squared singular values that may be
    /// dropped (0 keeps every basis; larger is faster and less accurate).
    #[arg(long, value_parser = parse_finite)]
    pub(crate) accuracy: Option<f32>,
    /// Sun elevation of the built-in sky, degrees in [−90, 90].
    #[arg(long, default_value_t = 35.0, allow_hyphen_values = true, value_parser = parse_elevation)]
    pub(crate) sun_elevation: f32,
    /// Sun azimuth of the built-in sky, degrees (0 = towards −Z, 90 = towards +X).
    #[arg(long, default_value_t = 30.0, allow_hyphen_values = true, value_parser = parse_finite)]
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

/// An f32 that is finite: NaN, infinities and values beyond f32's range (which parse as
/// infinite) are refused by clap, naming the flag.
fn parse_finite(s: &str) -> Result<f32, String> {
    let v: f32 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_nan() {
        return Err("not a number (NaN)".into());
    }
    if v.is_infinite() {
        return Err(format!(
            "`{s}` is infinite or beyond f32's range (±{:e})",
            f32::MAX
        ));
    }
    Ok(v)
}

/// A sun elevation: finite degrees in [−90, 90].
fn parse_elevation(s: &str) -> Result<f32, String> {
    let v = parse_finite(s)?;
    if !(-90.0..=90.0).contains(&v) {
        return Err(format!("{v}° is outside [−90°, 90°]"));
    }
    Ok(v)
}

/// A vertical field of view: degrees in (0, 179), the range the camera accepts.
fn parse_fov(s: &str) -> Result<f32, String> {
    let v = parse_finite(s)?;
    if !(v > 0.0 && v < 179.0) {
        return Err(format!("{v}° is outside (0°, 179°)"));
    }
    Ok(v)
}

fn parse_vec3(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected X,Y,Z, got `{s}`"));
    }
    let mut v = [0.0f32; 3];
    for (dst, p) in v.iter_mut().zip(&parts) {
        *dst = parse_finite(p)?;
    }
    Ok(v)
}

/// An up vector: [`parse_vec3`], not zero (a zero vector has no direction).
fn parse_up(s: &str) -> Result<[f32; 3], String> {
    let v = parse_vec3(s)?;
    if glam::Vec3::from_array(v).normalize_or_zero() == glam::Vec3::ZERO {
        return Err("the up vector must not be zero (or too small to normalise)".into());
    }
    Ok(v)
}

/// One side of an image size.
fn parse_side(s: &str) -> anyhow::Result<u32> {
    use std::num::IntErrorKind;
    let t = s.trim();
    t.parse::<u32>().map_err(|e| match e.kind() {
        IntErrorKind::PosOverflow => {
            anyhow::anyhow!("{t} pixels is too large (at most {})", u32::MAX)
        }
        IntErrorKind::Empty => anyhow::anyhow!("a side is empty"),
        _ => anyhow::anyhow!("`{t}` is not a whole number of pixels"),
    })
}

/// Parses `256` or `320x240` into (width, height).
pub(crate) fn parse_res(s: &str) -> anyhow::Result<(u32, u32)> {
    let (w, h) = match s.split_once(['x', 'X']) {
        Some((w, h)) => (parse_side(w)?, parse_side(h)?),
        None => {
            let n = parse_side(s)?;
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
        let e = parse_res("4294967297").unwrap_err().to_string();
        assert!(e.contains("too large") && e.contains("4294967295"), "{e}");
        assert!(parse_res("64x").unwrap_err().to_string().contains("empty"));
    }

    #[test]
    fn floats_must_be_finite_and_in_range() {
        assert_eq!(parse_finite("-2.5").unwrap(), -2.5);
        assert!(parse_finite("nan").unwrap_err().contains("NaN"));
        assert!(parse_finite("inf").unwrap_err().contains("infinite"));
        assert!(parse_finite("1e39").unwrap_err().contains("f32"));
        assert!(parse_elevation("1000").unwrap_err().contains("90"));
        assert_eq!(parse_elevation("-90").unwrap(), -90.0);
        assert!(parse_fov("0").is_err() && parse_fov("179").is_err());
        assert!(parse_up("0,0,0").unwrap_err().contains("zero"));
        assert!(parse_up("0,1e-30,0").is_err());
        assert_eq!(parse_up("0,2,0").unwrap(), [0.0, 2.0, 0.0]);
    }

    #[test]
    fn vectors_parse() {
        assert_eq!(parse_vec3("1, 2,3").unwrap(), [1.0, 2.0, 3.0]);
        assert!(parse_vec3("1,2").is_err());
        assert!(parse_vec3("1,nan,2").is_err());
    }
}
