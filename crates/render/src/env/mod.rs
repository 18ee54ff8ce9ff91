//! Distant lighting: environment maps (lat-long or six-face cross, EXR or HDR), the built-in
//! procedural sky, and their energy-preserving projection onto the bake's cubemap.
//!
//! An [`Environment`] is held as a cubemap of its own ("env cube", [`DEFAULT_ENV_RES`] texels
//! per face edge, finer than the bake's `R`), each texel carrying the *energy* `L·Δω` that falls
//! in it. Source pixels reach the env cube, and env texels reach the bake cubemap, by bilinear
//! splatting of their energy: the four weights sum to one, so every joule arrives somewhere and a
//! sun smaller than a texel keeps its energy at any rotation (no aliasing).
//!
//! # Orientation
//!
//! *Lat-long* (equirectangular, width = 2 × height): pixel (row `r`, column `c`) of a `W × H`
//! image is centred at polar angle `θ = π (r + ½) / H` from +Y and azimuth
//! `φ = 2π ((c + ½) / W − ½)`, direction `(sin θ sin φ, cos θ, −sin θ cos φ)`. So the top row
//! faces +Y, the centre column faces −Z, the column at three quarters of the width faces +X and
//! the left edge faces +Z.
//!
//! *Cross* (width : height = 4 : 3, face edge `F = W/4`): a horizontal cross of tiles
//! (in tile units, column, row) +Y (1, 0); −X (0, 1), +Z (1, 1), +X (2, 1), −Z (3, 1);
//! −Y (1, 2). Each tile holds its face in the orientation of [`cubemap`]: tile pixel
//! (`u` right, `v` down) is texel `(face, v, u)`.
//!
//! # Rotation
//!
//! [`rotation`] turns the environment: the light that came from direction `d` comes from
//! `R d` afterwards (`L'(ω) = L(Rᵀ ω)`), with `R = R_y(yaw) · R_x(pitch) · R_z(roll)`,
//! right-handed. A yaw of 90° equals the lat-long file with its columns moved a quarter width
//! to the left (`new[c] = old[c + W/4]`).

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use cubemap::{Cubemap, direction_to_face, face_direction};
use glam::{DMat3, DVec3};

use crate::error::RenderError;

mod sky;
pub use sky::{SkyParams, sky_environment, sky_environment_with_res};

/// The most pixels an `.exr` environment image may declare (16384 × 8192, 1.5 GiB as f32 RGB):
/// a larger header is refused before anything is allocated. (`.hdr` files are held to the
/// `image` crate's default limit of 512 MiB per allocation.)
pub const MAX_ENV_PIXELS: usize = 1 << 27;

/// The largest environment file read: [`MAX_ENV_PIXELS`] as uncompressed f32 RGBA, and 64 MiB
/// for headers and offset tables.
pub const MAX_ENV_FILE_BYTES: u64 = MAX_ENV_PIXELS as u64 * 16 + (64 << 20);

/// Default env-cube resolution: 128 texels per face edge (0.7° texels), four times the bake's
/// default `R = 32`.
pub const DEFAULT_ENV_RES: usize = 128;

/// Most pixels an EXR file may declare per byte of its size (see [`decode_env_image`]).
pub const MAX_PIXELS_PER_BYTE: u64 = 4096;

/// The rotation applied to the environment, `R_y(yaw) · R_x(pitch) · R_z(roll)` (degrees).
pub fn rotation(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> DMat3 {
    DMat3::from_rotation_y(yaw_deg.to_radians())
        * DMat3::from_rotation_x(pitch_deg.to_radians())
        * DMat3::from_rotation_z(roll_deg.to_radians())
}

/// Unit direction of the lat-long point `(x, y) ∈ [0, 1]²` (fractions of width and height).
pub fn lat_long_direction(x: f64, y: f64) -> DVec3 {
    let theta = PI * y;
    let phi = 2.0 * PI * (x - 0.5);
    DVec3::new(
        theta.sin() * phi.sin(),
        theta.cos(),
        -theta.sin() * phi.cos(),
    )
}

/// Bilinear weights of direction `d` over the four texel centres around it, continued across
/// face edges: a neighbour beyond the face is the texel of the adjacent face that contains the
/// neighbour's (virtual) centre. The weights sum to one and vary continuously with `d`, so
/// splatting with them neither loses energy nor aliases at face seams (the clamped
/// [`Cubemap::bilinear`] would pile a half-texel strip onto each edge texel).
/// `shaders/cube.wgsl` has the f32 twin.
pub fn seamless_bilinear(cube: &Cubemap, d: DVec3) -> [(usize, f64); 4] {
    let (face, s, t) = direction_to_face(d);
    let r = cube.r() as f64;
    let x = (s + 1.0) * 0.5 * r - 0.5;
    let y = (t + 1.0) * 0.5 * r - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let texel = |u: i64, v: i64| seam_texel(cube, face, u, v);
    [
        (texel(x0, y0), (1.0 - fx) * (1.0 - fy)),
        (texel(x0 + 1, y0), fx * (1.0 - fy)),
        (texel(x0, y0 + 1), (1.0 - fx) * fy),
        (texel(x0 + 1, y0 + 1), fx * fy),
    ]
}

/// Texel `(u, v)` of `face`, or, for `u` or `v` one beyond the face (−1 or r), the texel of
/// the adjacent face that holds that virtual texel's centre: the corners of
/// [`seamless_bilinear`].
pub fn seam_texel(cube: &Cubemap, face: usize, u: i64, v: i64) -> usize {
    let ri = cube.r() as i64;
    if (0..ri).contains(&u) && (0..ri).contains(&v) {
        cube.index(face, v as usize, u as usize)
    } else {
        let r = cube.r() as f64;
        let s = 2.0 * (u as f64 + 0.5) / r - 1.0;
        let t = 2.0 * (v as f64 + 0.5) / r - 1.0;
        cube.texel_of(face_direction(face, s, t))
    }
}

/// [`seam_texel`] of every `(face, u, v)`, `u, v ∈ [−1, r]`, at
/// `(face · (r + 2) + v + 1) · (r + 2) + u + 1`: the table pass 1 reads its bilinear corners
/// from (`seam` in `shaders/light.wgsl`).
pub fn seam_table(cube: &Cubemap) -> Vec<u32> {
    let r = cube.r() as i64;
    let mut t = Vec::with_capacity(6 * (cube.r() + 2) * (cube.r() + 2));
    for face in 0..6 {
        for v in -1..=r {
            for u in -1..=r {
                t.push(seam_texel(cube, face, u, v) as u32);
            }
        }
    }
    t
}

/// A decoded, validated environment image: linear RGB, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB radiance, `rgb[row · width + column]`.
    pub rgb: Vec<[f32; 3]>,
}

/// The layout of an environment image, told by its aspect ratio.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvLayout {
    /// Equirectangular, width = 2 × height.
    LatLong,
    /// Horizontal cross, width : height = 4 : 3.
    Cross,
}

impl EnvImage {
    /// Checks the values (finite, non-negative) and tells the layout from the aspect ratio.
    pub fn validate(&self, path: &Path) -> Result<EnvLayout, RenderError> {
        let bad = |reason: String| RenderError::BadEnvironment {
            path: path.to_path_buf(),
            reason,
        };
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 || self.rgb.len() != w * h {
            return Err(bad(format!(
                "{}×{} image with {} pixels",
                self.width,
                self.height,
                self.rgb.len()
            )));
        }
        for (i, px) in self.rgb.iter().enumerate() {
            for (c, &v) in px.iter().enumerate() {
                let what = if v.is_nan() {
                    "NaN"
                } else if v.is_infinite() {
                    "an infinite value"
                } else if v < 0.0 {
                    "a negative value"
                } else {
                    continue;
                };
                return Err(bad(format!(
                    "{what} ({v}) in channel {c} at row {}, column {}",
                    i / w,
                    i % w
                )));
            }
        }
        if w == 2 * h {
            Ok(EnvLayout::LatLong)
        } else if 3 * w == 4 * h && w % 4 == 0 {
            Ok(EnvLayout::Cross)
        } else {
            Err(bad(format!(
                "{w}×{h} is neither a 2:1 lat-long nor a 4:3 horizontal cross"
            )))
        }
    }
}

/// Reads an `.exr` (through `exr`) or `.hdr` (through `image`) file into linear RGB.
///
/// The values are validated (see [`EnvImage::validate`]).
pub fn read_env_image(path: &Path) -> Result<EnvImage, RenderError> {
    let read_err = |reason: String| RenderError::Read {
        path: path.to_path_buf(),
        reason,
    };
    // Told before the extension, so that a folder or a missing file is called what it is.
    let meta = std::fs::metadata(path).map_err(|e| read_err(e.to_string()))?;
    if meta.is_dir() {
        return Err(read_err(
            "is a folder; name an .exr or .hdr file in it".into(),
        ));
    }
    if !meta.is_file() {
        return Err(read_err(
            "is not a regular file (a device, FIFO or socket)".into(),
        ));
    }
    env_format(path)?;
    if meta.len() > MAX_ENV_FILE_BYTES {
        return Err(read_err(format!(
            "{} bytes is more than an environment map may hold ({MAX_ENV_FILE_BYTES} bytes)",
            meta.len()
        )));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| {
            use std::io::Read;
            f.take(MAX_ENV_FILE_BYTES + 1).read_to_end(&mut bytes)
        })
        .map_err(|e| read_err(e.to_string()))?;
    if bytes.len() as u64 > MAX_ENV_FILE_BYTES {
        return Err(read_err(
            "grew past the size limit while it was read".into(),
        ));
    }
    decode_env_image(&bytes, path)
}

/// The lower-case extension of `path` if it names a format [`decode_env_image`] reads.
fn env_format(path: &Path) -> Result<String, RenderError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "exr" | "hdr" => Ok(ext),
        _ => Err(RenderError::Read {
            path: path.to_path_buf(),
            reason: format!("unknown environment format '.{ext}' (expected .exr or .hdr)"),
        }),
    }
}

/// Decodes the bytes of an `.exr` or `.hdr` file (told by the extension of `path`, which
/// also names the source in errors) into linear RGB, as [`read_env_image`] does for a file.
///
/// The values are validated (see [`EnvImage::validate`]).
pub fn decode_env_image(bytes: &[u8], path: &Path) -> Result<EnvImage, RenderError> {
    let read_err = |reason: String| RenderError::Read {
        path: path.to_path_buf(),
        reason,
    };
    let img = match env_format(path)?.as_str() {
        "exr" => {
            use exr::prelude::{ReadChannels, ReadLayers};
            // The header alone sizes the pixel buffer: refuse a huge one before allocating.
            let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
                .map_err(|e| read_err(e.to_string()))?;
            if let Some(size) = meta
                .headers
                .iter()
                .map(|h| h.layer_size)
                .find(|s| s.area() > MAX_ENV_PIXELS)
            {
                return Err(read_err(format!(
                    "{}×{} pixels exceed the limit of {MAX_ENV_PIXELS} pixels",
                    size.width(),
                    size.height()
                )));
            }
            // A header may declare far more pixels than the file can hold: exr then allocates
            // and fills the whole image before it finds the data missing (gigabytes for a file
            // of a few hundred bytes, `fuzz/regressions/env_exr`). No EXR compression packs more
            // than a few hundred RGB pixels into a byte (deflate's limit is 1032:1, 6 bytes a
            // pixel at half precision), so refuse more than MAX_PIXELS_PER_BYTE.
            let declared: u64 = meta
                .headers
                .iter()
                .map(|h| h.layer_size.area() as u64)
                .sum();
            if declared > MAX_PIXELS_PER_BYTE * bytes.len() as u64 {
                return Err(read_err(format!(
                    "the header declares {declared} pixels but the file has only {} bytes \
                     (more than {MAX_PIXELS_PER_BYTE} pixels per byte): it is truncated or damaged",
                    bytes.len()
                )));
            }
            // exr 1.74's DWA decoder allocates whatever size a section header declares (an
            // abort on a damaged file): refuse DWAA/DWAB before decoding.
            if let Some(h) = meta.headers.iter().find(|h| {
                matches!(
                    h.compression,
                    exr::compression::Compression::DWAA(_) | exr::compression::Compression::DWAB(_)
                )
            }) {
                return Err(read_err(format!(
                    "{:?}-compressed EXR files are not supported (the decoder trusts sizes in \
                     the file); re-save it with ZIP or PIZ compression",
                    h.compression
                )));
            }
            let image = exr::prelude::read()
                .no_deep_data()
                .largest_resolution_level()
                .rgba_channels(
                    |res, _| EnvImage {
                        width: res.width() as u32,
                        height: res.height() as u32,
                        rgb: vec![[0.0; 3]; res.width() * res.height()],
                    },
                    |img: &mut EnvImage, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                        let i = pos.y() * img.width as usize + pos.x();
                        img.rgb[i] = [r, g, b];
                    },
                )
                .first_valid_layer();
            let image = CheckedLayer(image).all_attributes();
            // Under `cargo fuzz` the blocks are decompressed on the calling thread: libFuzzer
            // needs a deterministic target, and exr's parallel decompression makes the
            // coverage of one input depend on thread timing (which block fails first, what the
            // pool and its channels did), ±5 edges for the same corpus run twice.
            #[cfg(fuzzing)]
            let image = image.non_parallel();
            let image = image
                .from_buffered(std::io::Cursor::new(bytes))
                .map_err(|e| read_err(e.to_string()))?;
            image.layer_data.channel_data.pixels
        }
        _ => {
            let dynimg = image::load_from_memory_with_format(bytes, image::ImageFormat::Hdr)
                .map_err(|e| read_err(e.to_string()))?;
            let rgb = dynimg.into_rgb32f();
            let (width, height) = rgb.dimensions();
            EnvImage {
                width,
                height,
                rgb: rgb.pixels().map(|p| p.0).collect(),
            }
        }
    };
    img.validate(path)?;
    Ok(img)
}

/// exr's `first_valid_layer()` with the check exr 1.74 leaves to a debug assertion: the blocks
/// it decodes are chosen by the offset table of the chosen layer, but a damaged multi-part file
/// can point that table at a chunk of another part (`fuzz/regressions/env_exr`).
/// exr then panics in debug builds and, in release builds, decodes the chunk with the wrong
/// header. Here such a chunk is an error.
struct CheckedLayer<L>(L);

struct CheckedLayerReader<R> {
    inner: R,
    /// The layer whose blocks the inner reader asked for.
    layer: std::cell::Cell<Option<usize>>,
}

impl<'s, L: exr::prelude::ReadLayers<'s>> exr::prelude::ReadLayers<'s> for CheckedLayer<L> {
    type Layers = L::Layers;
    type Reader = CheckedLayerReader<L::Reader>;

    fn create_layers_reader(
        &'s self,
        headers: &[exr::meta::header::Header],
    ) -> exr::error::Result<Self::Reader> {
        Ok(CheckedLayerReader {
            inner: self.0.create_layers_reader(headers)?,
            layer: std::cell::Cell::new(None),
        })
    }
}

impl<R: exr::image::read::image::LayersReader> exr::image::read::image::LayersReader
    for CheckedLayerReader<R>
{
    type Layers = R::Layers;

    fn filter_block(
        &self,
        meta: &exr::meta::MetaData,
        tile: exr::block::chunk::TileCoordinates,
        block: exr::block::BlockIndex,
    ) -> bool {
        let keep = self.inner.filter_block(meta, tile, block);
        if keep && self.layer.get().is_none() {
            self.layer.set(Some(block.layer));
        }
        keep
    }

    fn read_block(
        &mut self,
        headers: &[exr::meta::header::Header],
        block: exr::block::UncompressedBlock,
    ) -> exr::error::UnitResult {
        if self.layer.get() != Some(block.index.layer) {
            return Err(exr::error::Error::Invalid(
                format!(
                    "a chunk of part {} is listed in the offset table of part {}",
                    block.index.layer,
                    self.layer.get().unwrap_or(0)
                )
                .into(),
            ));
        }
        self.inner.read_block(headers, block)
    }

    fn into_layers(self) -> Self::Layers {
        self.inner.into_layers()
    }
}

/// Reads an environment map file and builds its env cube at [`DEFAULT_ENV_RES`].
pub fn load_environment(path: &Path) -> Result<Environment, RenderError> {
    let img = read_env_image(path)?;
    Environment::from_image(&img, DEFAULT_ENV_RES, path)
}

/// Distant radiance that can be rotated and projected onto a cubemap.
#[derive(Clone, Debug)]
pub struct Environment {
    cube: Cubemap,
    /// Energy `L·Δω` per env texel, RGB.
    energy: Vec<[f64; 3]>,
    /// Mean radiance per env texel, RGB (`energy / Δω`).
    radiance: Vec<[f64; 3]>,
    label: String,
}

/// Splat accumulator onto a cubemap: energy per texel.
struct Splat<'a> {
    cube: &'a Cubemap,
    acc: Vec<[f64; 3]>,
}

impl<'a> Splat<'a> {
    fn new(cube: &'a Cubemap) -> Self {
        Self {
            cube,
            acc: vec![[0.0; 3]; cube.lights()],
        }
    }

    fn add(&mut self, d: DVec3, energy: [f64; 3]) {
        for (j, w) in seamless_bilinear(self.cube, d) {
            for c in 0..3 {
                self.acc[j][c] += w * energy[c];
            }
        }
    }
}

fn scale3(v: [f32; 3], s: f64) -> [f64; 3] {
    [v[0] as f64 * s, v[1] as f64 * s, v[2] as f64 * s]
}

impl Environment {
    /// Builds the env cube (resolution `res`) from a validated image (lat-long or cross).
    /// `path` only names the source in errors.
    pub fn from_image(img: &EnvImage, res: usize, path: &Path) -> Result<Self, RenderError> {
        let layout = img.validate(path)?;
        let cube = Cubemap::new(res.max(1));
        let mut splat = Splat::new(&cube);
        let (w, h) = (img.width as usize, img.height as usize);
        match layout {
            EnvLayout::LatLong => {
                // Sub-sample source pixels wider than half an env texel so every env texel
                // receives energy; each sub-pixel carries its exact solid angle.
                let s = ((8 * cube.r()) as f64 / w as f64).ceil().max(1.0) as usize;
                let (sw, sh) = (w * s, h * s);
                let dphi = 2.0 * PI / sw as f64;
                for sr in 0..sh {
                    let (t0, t1) = (PI * sr as f64 / sh as f64, PI * (sr + 1) as f64 / sh as f64);
                    let domega = dphi * (t0.cos() - t1.cos());
                    let y = (sr as f64 + 0.5) / sh as f64;
                    let row = sr / s;
                    for sc in 0..sw {
                        let px = img.rgb[row * w + sc / s];
                        if px == [0.0; 3] {
                            continue;
                        }
                        let d = lat_long_direction((sc as f64 + 0.5) / sw as f64, y);
                        splat.add(d, scale3(px, domega));
                    }
                }
            }
            EnvLayout::Cross => {
                let f = w / 4;
                let s = (2 * cube.r()).div_ceil(f).max(1);
                let fine = Cubemap::new(f * s);
                // Tile origin (column, row) in tile units, by face +X −X +Y −Y +Z −Z.
                const TILES: [(usize, usize); 6] = [(2, 1), (0, 1), (1, 0), (1, 2), (1, 1), (3, 1)];
                for (face, (tc, tr)) in TILES.iter().enumerate() {
                    for v in 0..f * s {
                        for u in 0..f * s {
                            let px = img.rgb[(tr * f + v / s) * w + tc * f + u / s];
                            let j = fine.index(face, v, u);
                            splat.add(fine.direction(j), scale3(px, fine.solid_angle(j)));
                        }
                    }
                }
            }
        }
        let energy = splat.acc;
        Ok(Self::from_energy(cube, energy, path.display().to_string()))
    }

    fn from_energy(cube: Cubemap, energy: Vec<[f64; 3]>, label: String) -> Self {
        let radiance = energy
            .iter()
            .zip(cube.solid_angles())
            .map(|(e, &dw)| [e[0] / dw, e[1] / dw, e[2] / dw])
            .collect();
        Self {
            cube,
            energy,
            radiance,
            label,
        }
    }

    /// The same light on an env cube of resolution `res` (energy splatted texel by texel, so
    /// the total is kept). A coarser env cube (about 4 R) makes pass 1 cheaper.
    pub fn resampled(&self, res: usize) -> Environment {
        let cube = Cubemap::new(res.max(1));
        let mut splat = Splat::new(&cube);
        for (e, en) in self.energy.iter().enumerate() {
            splat.add(self.cube.direction(e), *en);
        }
        let energy = splat.acc;
        Self::from_energy(cube, energy, self.label.clone())
    }

    /// Where the light came from (file name or `sky`).
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The env cube's geometry.
    pub fn cube(&self) -> &Cubemap {
        &self.cube
    }

    /// Energy `L·Δω` of each env texel, RGB.
    pub fn energies(&self) -> &[[f64; 3]] {
        &self.energy
    }

    /// Mean radiance of each env texel, RGB.
    pub fn radiances(&self) -> &[[f64; 3]] {
        &self.radiance
    }

    /// `∫ L dω` over the sphere, RGB.
    pub fn total_energy(&self) -> [f64; 3] {
        self.energy
            .iter()
            .fold([0.0; 3], |a, e| [a[0] + e[0], a[1] + e[1], a[2] + e[2]])
    }

    /// Radiance seen along `dir` (not rotated): [`seamless_bilinear`] over the env cube.
    pub fn radiance(&self, dir: DVec3) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (j, w) in seamless_bilinear(&self.cube, dir) {
            for c in 0..3 {
                out[c] += w * self.radiance[j][c];
            }
        }
        out
    }

    /// Radiance `L_j` on `cube` of the environment turned by `rot` (see [`rotation`]): each
    /// env texel's energy is splatted ([`seamless_bilinear`]) at its rotated direction, then divided by
    /// `Δω_j`. `Σ_j L_j Δω_j` equals [`total_energy`](Self::total_energy) for any rotation.
    /// The GPU's pass 1 does the same in f32.
    pub fn project(&self, cube: &Cubemap, rot: DMat3) -> Vec<[f64; 3]> {
        let mut splat = Splat::new(cube);
        for (e, en) in self.energy.iter().enumerate() {
            splat.add(rot * self.cube.direction(e), *en);
        }
        splat
            .acc
            .iter()
            .zip(cube.solid_angles())
            .map(|(a, &dw)| [a[0] / dw, a[1] / dw, a[2] / dw])
            .collect()
    }
}

/// Builds an environment directly from per-env-texel radiance (for tests and tools).
pub fn environment_from_radiance(
    cube: Cubemap,
    radiance: &[[f64; 3]],
    label: &str,
) -> Result<Environment, RenderError> {
    let bad = |reason: String| RenderError::BadEnvironment {
        path: PathBuf::from(label),
        reason,
    };
    if radiance.len() != cube.lights() {
        return Err(bad(format!(
            "{} radiance values for {} env texels",
            radiance.len(),
            cube.lights()
        )));
    }
    if let Some(i) = radiance
        .iter()
        .position(|r| r.iter().any(|v| !v.is_finite() || *v < 0.0))
    {
        return Err(bad(format!("texel {i} has a non-finite or negative value")));
    }
    let energy = radiance
        .iter()
        .zip(cube.solid_angles())
        .map(|(r, &dw)| r.map(|v| v * dw))
        .collect();
    Ok(Environment::from_energy(cube, energy, label.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lat_long(w: u32, f: impl Fn(DVec3) -> [f32; 3]) -> EnvImage {
        let h = w / 2;
        let mut rgb = Vec::new();
        for r in 0..h {
            for c in 0..w {
                let d =
                    lat_long_direction((c as f64 + 0.5) / w as f64, (r as f64 + 0.5) / h as f64);
                rgb.push(f(d));
            }
        }
        EnvImage {
            width: w,
            height: h,
            rgb,
        }
    }

    fn lat_long_integral(img: &EnvImage) -> [f64; 3] {
        let (w, h) = (img.width as usize, img.height as usize);
        let mut acc = [0.0; 3];
        for r in 0..h {
            let (t0, t1) = (PI * r as f64 / h as f64, PI * (r + 1) as f64 / h as f64);
            let dw = 2.0 * PI / w as f64 * (t0.cos() - t1.cos());
            for c in 0..w {
                for k in 0..3 {
                    acc[k] += img.rgb[r * w + c][k] as f64 * dw;
                }
            }
        }
        acc
    }

    #[test]
    fn lat_long_orientation_as_documented() {
        let close = |a: DVec3, b: DVec3| (a - b).length() < 1e-12;
        assert!(close(lat_long_direction(0.5, 0.5), DVec3::NEG_Z));
        assert!(close(lat_long_direction(0.75, 0.5), DVec3::X));
        assert!(close(lat_long_direction(0.25, 0.5), DVec3::NEG_X));
        assert!(close(lat_long_direction(0.0, 0.5), DVec3::Z));
        assert!(close(lat_long_direction(0.3, 0.0), DVec3::Y));
        assert!(close(lat_long_direction(0.3, 1.0), DVec3::NEG_Y));
    }

    #[test]
    fn bright_pixel_lands_where_the_convention_says() {
        // One bright pixel at the centre of the image (−Z) and one at three quarters (+X).
        let (w, h) = (64usize, 32usize);
        let mut img = EnvImage {
            width: w as u32,
            height: h as u32,
            rgb: vec![[0.0; 3]; w * h],
        };
        img.rgb[(h / 2) * w + w / 2] = [100.0, 0.0, 0.0];
        img.rgb[(h / 2) * w + 3 * w / 4] = [0.0, 100.0, 0.0];
        let env = Environment::from_image(&img, 16, Path::new("<test>")).unwrap();
        let cube = Cubemap::new(8);
        let l = env.project(&cube, DMat3::IDENTITY);
        let argmax = |c: usize| {
            (0..l.len())
                .max_by(|&a, &b| l[a][c].total_cmp(&l[b][c]))
                .unwrap()
        };
        assert!(cube.direction(argmax(0)).dot(DVec3::NEG_Z) > 0.95);
        assert!(cube.direction(argmax(1)).dot(DVec3::X) > 0.95);
        // Yaw 90° moves −Z content to −X.
        let l = env.project(&cube, rotation(90.0, 0.0, 0.0));
        let j = (0..l.len())
            .max_by(|&a, &b| l[a][0].total_cmp(&l[b][0]))
            .unwrap();
        assert!(cube.direction(j).dot(DVec3::NEG_X) > 0.95);
    }

    #[test]
    fn seam_table_gives_the_corners_of_seamless_bilinear() {
        // Pass 1 reads its corners from the table at (face, ⌊x⌋, ⌊y⌋) and the three
        // neighbours; every direction, near seams and cube corners too, must get the twin's.
        for r in [1usize, 3, 8, 16] {
            let cube = Cubemap::new(r);
            let table = seam_table(&cube);
            let w = r + 2;
            assert_eq!(table.len(), 6 * w * w);
            let mut n = 0u64;
            let mut check = |d: DVec3| {
                let (face, s, t) = direction_to_face(d);
                let x = ((s + 1.0) * 0.5 * r as f64 - 0.5).floor() as i64;
                let y = ((t + 1.0) * 0.5 * r as f64 - 0.5).floor() as i64;
                let at = |u: i64, v: i64| {
                    table[(face * w + (v + 1) as usize) * w + (u + 1) as usize] as usize
                };
                let got = [at(x, y), at(x + 1, y), at(x, y + 1), at(x + 1, y + 1)];
                let want = seamless_bilinear(&cube, d).map(|c| c.0);
                assert_eq!(got, want, "r {r}, d {d:?}");
                n += 1;
            };
            let k = 40;
            for i in 0..=k {
                for j in 0..=k {
                    let a = 2.0 * i as f64 / k as f64 - 1.0;
                    let b = 2.0 * j as f64 / k as f64 - 1.0;
                    for d in [
                        DVec3::new(1.0, a, b),
                        DVec3::new(-1.0, a, b),
                        DVec3::new(a, 1.0, b),
                        DVec3::new(a, -1.0, b),
                        DVec3::new(a, b, 1.0),
                        DVec3::new(a, b, -1.0),
                    ] {
                        check(d);
                    }
                }
            }
            assert!(n > 6 * 40 * 40);
        }
    }

    #[test]
    fn projection_preserves_energy_of_a_tiny_sun() {
        // A single bright pixel (a sun of 0.03 sr / 1000) on a faint sky, at many rotations.
        let mut img = lat_long(256, |d| [0.1 + 0.05 * d.y.max(0.0) as f32, 0.2, 0.3]);
        let w = img.width as usize;
        img.rgb[20 * w + 77] = [5.0e4, 4.0e4, 3.0e4];
        let source = lat_long_integral(&img);
        let env = Environment::from_image(&img, 32, Path::new("<test>")).unwrap();
        let cube = Cubemap::new(6);
        for (yaw, pitch, roll) in [(0.0, 0.0, 0.0), (13.0, 7.0, 3.0), (200.0, -45.0, 91.0)] {
            let l = env.project(&cube, rotation(yaw, pitch, roll));
            for c in 0..3 {
                let got: f64 = l
                    .iter()
                    .zip(cube.solid_angles())
                    .map(|(v, dw)| v[c] * dw)
                    .sum();
                assert!(
                    (got / source[c] - 1.0).abs() < 1e-10,
                    "channel {c} at {yaw},{pitch},{roll}: {got} vs {}",
                    source[c]
                );
            }
        }
    }

    #[test]
    fn constant_environment_projects_to_a_constant() {
        let img = lat_long(64, |_| [1.0, 2.0, 3.0]);
        let env = Environment::from_image(&img, 16, Path::new("<test>")).unwrap();
        // Splatting is energy-exact; texel by texel it reproduces a constant to a few percent
        // (worst at cube corners).
        let total = env.total_energy();
        for c in 0..3 {
            assert!((total[c] / (4.0 * PI * (c + 1) as f64) - 1.0).abs() < 1e-9);
        }
        let cube = Cubemap::new(4);
        let l = env.project(&cube, rotation(30.0, 10.0, 0.0));
        for v in &l {
            assert!((v[0] - 1.0).abs() < 0.1, "{v:?}");
        }
    }

    #[test]
    fn cross_layout_faces_as_documented() {
        // Fill each tile of the cross with the radiance of a direction function, then check the
        // env cube agrees with the function at each face centre.
        let f = 8usize;
        let fun = |d: DVec3| [(d.x + 1.0) as f32, (d.y + 1.0) as f32, (d.z + 1.0) as f32];
        let fine = Cubemap::new(f);
        let tiles = [(2, 1), (0, 1), (1, 0), (1, 2), (1, 1), (3, 1)];
        let mut rgb = vec![[0.0; 3]; 4 * f * 3 * f];
        for (face, (tc, tr)) in tiles.iter().enumerate() {
            for v in 0..f {
                for u in 0..f {
                    rgb[(tr * f + v) * 4 * f + tc * f + u] =
                        fun(fine.direction(fine.index(face, v, u)));
                }
            }
        }
        let img = EnvImage {
            width: (4 * f) as u32,
            height: (3 * f) as u32,
            rgb,
        };
        assert_eq!(img.validate(Path::new("x")).unwrap(), EnvLayout::Cross);
        let env = Environment::from_image(&img, 8, Path::new("<test>")).unwrap();
        for axis in [
            DVec3::X,
            DVec3::NEG_X,
            DVec3::Y,
            DVec3::NEG_Y,
            DVec3::Z,
            DVec3::NEG_Z,
        ] {
            let r = env.radiance(axis);
            let want = fun(axis);
            for c in 0..3 {
                assert!(
                    (r[c] - want[c] as f64).abs() < 0.15,
                    "{axis}: {r:?} vs {want:?}"
                );
            }
        }
    }

    /// `save_exr`'s bytes of a small lat-long image.
    fn exr_bytes(name: &str) -> Vec<u8> {
        let (w, h) = (8u32, 4u32);
        let rgb = (0..w * h).map(|i| [i as f32, 0.5, 2.0]).collect();
        let dir = std::env::temp_dir().join(format!("render-env-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        crate::output::save_exr(
            &p,
            &crate::Image {
                width: w,
                height: h,
                rgb,
            },
        )
        .unwrap();
        std::fs::read(&p).unwrap()
    }

    #[test]
    fn exr_bytes_decode_like_the_file() {
        let bytes = exr_bytes("ok.exr");
        let img = decode_env_image(&bytes, Path::new("x.exr")).unwrap();
        assert_eq!((img.width, img.height), (8, 4));
        assert_eq!(img.rgb[13], [13.0, 0.5, 2.0]);
        let err = decode_env_image(&bytes, Path::new("x.png")).unwrap_err();
        assert!(
            err.to_string().contains("unknown environment format"),
            "{err}"
        );
    }

    #[test]
    fn exr_with_a_huge_data_window_is_refused_before_allocating() {
        // A damaged seed of the `env_exr` fuzz target: a data window of 2³⁰ × 8 pixels in a
        // 600-byte file, which would need 103 GB, is refused from the header.
        let mut bytes = exr_bytes("huge.exr");
        let tag = b"dataWindow\0box2i\0";
        let at = bytes
            .windows(tag.len())
            .position(|w| w == tag)
            .expect("dataWindow attribute")
            + tag.len()
            + 4;
        bytes[at + 8..at + 12].copy_from_slice(&0x3FFF_FFF0i32.to_le_bytes());
        let err = decode_env_image(&bytes, Path::new("huge.exr")).unwrap_err();
        assert!(matches!(err, RenderError::Read { .. }), "{err}");
        assert!(err.to_string().contains("exceed the limit"), "{err}");
    }

    #[test]
    fn bad_images_are_rejected() {
        let ok = lat_long(16, |_| [1.0; 3]);
        let p = Path::new("bad.exr");
        for (v, word) in [
            (f32::NAN, "NaN"),
            (f32::INFINITY, "infinite"),
            (-1.0, "negative"),
        ] {
            let mut img = ok.clone();
            img.rgb[5][1] = v;
            let err = img.validate(p).unwrap_err().to_string();
            assert!(err.contains(word), "{err}");
        }
        let wrong = EnvImage {
            width: 10,
            height: 7,
            rgb: vec![[0.0; 3]; 70],
        };
        let err = wrong.validate(p).unwrap_err().to_string();
        assert!(err.contains("neither"), "{err}");
    }
}
