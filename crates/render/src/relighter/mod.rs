//! The GPU relighter: pipelines and buffers of the three passes and the output pass
//! (docs/design.md §7).
//!
//! The model is uploaded once, in tiles laid out for coalesced vec4 reads: the rows of all
//! `W_i` in tiles of [`W_TILE`] consecutive rows (`N × ⌈count/4⌉` vec4s, m-major, 4 rows per
//! vec4) and `U_i` in pixel tiles of at most [`U_TILE`] pixels of one block (`n × ⌈len/4⌉`
//! vec4s, k-major, 4 pixels per vec4); one invocation evaluates 4 rows or 4 pixels. Tiles are
//! packed into chunks no larger than one storage binding, and each chunk is dispatched with
//! its own bind group, so a model larger than a binding (a 1024² global-PCA model) is split
//! rather than clamped; a single tile that cannot fit is an error. The environment is uploaded
//! once per [`Relighter::set_environment`]; a frame writes only the 96-byte frame uniform (and
//! the block table when the truncation changes).
//!
//! Every GPU call runs inside error scopes ([`RenderError::OutOfMemory`],
//! [`RenderError::Gpu`]); once the device is lost, every call is [`RenderError::DeviceLost`].
//!
//! Files: `build` (the steps of [`Relighter::new`]), `model_buffers` and `env_upload` (what it
//! uploads), `frame` (a frame and the stage profile), `readback`, `layout` (the GPU structs and
//! the tile packing) and `wgpu_util`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use compress::Model;

use crate::env::Environment;
use crate::error::RenderError;
use crate::validate::validate_model;

mod build;
mod env_upload;
mod frame;
mod layout;
mod model_buffers;
mod readback;
mod wgpu_util;

use env_upload::{EnvTargets, env_buffers};
use layout::GpuBlock;
use wgpu_util::{Limits, scoped};

/// Pixels per pass-3 workgroup (one tile of `U_i`, 16 invocations of 4 pixels).
pub const U_TILE: usize = 64;
/// Rows of `W` (consecutive in block order, across blocks) per pass-2 workgroup (16
/// invocations of 4 rows).
pub const W_TILE: usize = 64;
/// The stages of a frame, each its own compute pass (and timestamp pair): pass 1 (splat and
/// project), pass 2, pass 3 for surface pixels, pass 3 for background pixels (both write the
/// linear and the tone-mapped display values), and the output: the copy of the display values
/// into the display texture.
pub const STAGES: [&str; 5] = ["light", "block_coeffs", "surface", "background", "output"];
/// Tiles (of 16 invocations) per pass-2 and pass-3 workgroup on a GPU: 64 invocations.
pub const GPU_TILES_PER_GROUP: u32 = 4;
/// Bytes of the uniform binding through which pass 2 reads `L_g` (`LG_UNIFORM` vec4s in
/// `blocks.wgsl`); larger `N` read it from storage.
const LG_UNIFORM_BYTES: u64 = 4096 * 16;
/// Env texels per pass-1 `splat` invocation (`SPLAT_RUN` in `light.wgsl`): a run along one
/// env-cube row.
const SPLAT_RUN: u32 = 64;
/// Lanes over which `splat` interleaves its runs (`SPLAT_LANES` in `light.wgsl`).
const SPLAT_LANES: u32 = 8;

/// Invocations of pass 1's `splat` on an env cube of resolution `env_r`: one per run of
/// [`SPLAT_RUN`] texels of a row, rounded up to a multiple of [`SPLAT_LANES`] (the shader
/// interleaves the runs over the lanes and skips the padding).
fn splat_invocations(env_r: u32) -> u32 {
    let runs = 6 * env_r * env_r.div_ceil(SPLAT_RUN);
    runs.div_ceil(SPLAT_LANES) * SPLAT_LANES
}

/// Row pitch, in pixels, of the display buffer of an image `width` wide: a multiple of 64, so
/// that its rows (4 bytes a pixel) meet the 256-byte alignment of a buffer-to-texture copy.
pub(super) fn display_pitch(width: u32) -> u32 {
    width.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT / 4)
}

/// How long a frame or readback may take before the device counts as lost.
const GPU_TIMEOUT: Duration = Duration::from_secs(120);

/// What a frame cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameStats {
    /// GPU time of the frame (first pass begins → last pass ends) from timestamp queries,
    /// where the adapter has them.
    pub gpu_ms: Option<f64>,
    /// GPU time of each stage, in the order of [`STAGES`], from timestamps (0 for a stage this
    /// frame did not run, see `stages_run`). lavapipe's per-pass timestamps do not bracket the
    /// work; [`Relighter::profile_stages`] times each stage on any adapter.
    pub pass_ms: Option<[f64; 5]>,
    /// Submit → done, as seen by the host.
    pub wall_ms: f64,
    /// Model cost per active pixel with this frame's truncation, `Σ k_i (N + p_i) / P`.
    pub cost_per_pixel: f64,
    /// Total multiply-adds per frame (per colour channel), `Σ k_i (N + p_i)`.
    pub cost_total: u64,
    /// Local bases used this frame, `Σ k_i`.
    pub bases_used: u64,
    /// The stages of [`STAGES`] this frame ran. A frame whose rotation and environment are
    /// those of the last frame reuses its `L_g` (no pass 1); one whose rotation, environment
    /// and truncation are the last frame's reuses its linear image and runs only the tone map
    /// (in the output stage, before the copy).
    pub stages_run: [bool; 5],
}

impl FrameStats {
    /// The frame's time for timing loops: the GPU's timestamps where they bracket the work,
    /// the wall clock (submit → done) on a CPU adapter, whose timestamps do not (lavapipe).
    pub fn frame_ms(&self, cpu_adapter: bool) -> f64 {
        match self.gpu_ms {
            Some(ms) if !cpu_adapter => ms,
            _ => self.wall_ms,
        }
    }
}

/// One chunk on the GPU: its tile table, its floats and the bind group using them.
struct Chunk {
    tiles: u32,
    bind: wgpu::BindGroup,
    _buffers: [wgpu::Buffer; 2],
}

struct Timestamps {
    set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    period_ns: f64,
}

struct EnvBuffers {
    r: u32,
    texels: u32,
    splat_bind: wgpu::BindGroup,
    background_bind: Option<wgpu::BindGroup>,
    _buffers: [wgpu::Buffer; 2],
}

struct Pipelines {
    splat: wgpu::ComputePipeline,
    normalize: wgpu::ComputePipeline,
    project: wgpu::ComputePipeline,
    coeffs: wgpu::ComputePipeline,
    surface: wgpu::ComputePipeline,
    background: wgpu::ComputePipeline,
    tonemap: wgpu::ComputePipeline,
}

/// GPU evaluation of one model: pipelines, the uploaded model, the environment and the output.
pub struct Relighter {
    width: u32,
    height: u32,
    cube_r: u32,
    n_global: u32,
    lights: u32,
    active_pixels: usize,
    max_groups: u32,
    /// Tiles per pass-2 and pass-3 workgroup.
    tiles_per_group: u32,
    /// Pass 1 projects with `project_serial` (CPU adapters) rather than `project`.
    project_serial: bool,
    /// Pass 1 projects with `project_gather` (a selection basis, [`Model::lit`]).
    project_gather: bool,
    /// Block table and singular values kept on the host to recompute `k_i` on a new accuracy.
    model_blocks: Vec<compress::Block>,
    sigma: Vec<f32>,
    gpu_blocks: Vec<GpuBlock>,
    accuracy: Option<f32>,
    keep: Vec<u32>,
    cost_total: u64,
    pipelines: Pipelines,
    frame_buf: wgpu::Buffer,
    blocks_buf: wgpu::Buffer,
    l_energy: wgpu::Buffer,
    /// [`crate::env::seam_table`] of the bake cubemap (pass 1's bilinear corners).
    seam: wgpu::Buffer,
    out: wgpu::Buffer,
    slots_buf: wgpu::Buffer,
    env_pixels: wgpu::Buffer,
    n_env_pixels: u32,
    normalize_bind: wgpu::BindGroup,
    project_bind: wgpu::BindGroup,
    w_chunks: Vec<Chunk>,
    u_chunks: Vec<Chunk>,
    env: EnvBuffers,
    tonemap_bind: wgpu::BindGroup,
    /// Display values (RGBA8 sRGB per pixel, rows [`display_pitch`] apart), written by pass 3
    /// and the tone-map pass and copied into `texture`.
    display: wgpu::Buffer,
    texture: wgpu::Texture,
    clear_out: bool,
    /// The rotation (yaw, pitch, roll bits) whose `L_g` pass 1 last computed with the current
    /// environment; `None` after [`Relighter::set_environment`].
    light_key: Option<[u32; 3]>,
    /// The rotation and truncation of the linear image now in `out` (with the current
    /// environment).
    image_key: Option<([u32; 3], Option<u32>)>,
    timestamps: Option<Timestamps>,
    writes: u64,
    bytes_written: u64,
    /// Set by the device-lost callback: why the device was lost.
    lost: Arc<Mutex<Option<String>>>,
    _keep_alive: Vec<wgpu::Buffer>,
}

impl Relighter {
    /// Validates the model, uploads it (split into chunks that fit the device's storage
    /// bindings) with the environment, and builds the pipelines. Passes 2 and 3 run one tile
    /// per workgroup (16 invocations) on a CPU adapter and [`GPU_TILES_PER_GROUP`] elsewhere.
    pub fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        model: &Model,
        env: &Environment,
    ) -> Result<Relighter, RenderError> {
        let tiles = if device.adapter_info().device_type == wgpu::DeviceType::Cpu {
            1
        } else {
            GPU_TILES_PER_GROUP
        };
        Self::with_tiles_per_group(device, queue, model, env, tiles)
    }

    /// [`new`](Self::new) with `tiles_per_group` tiles (of 16 invocations) per pass-2 and
    /// pass-3 workgroup, 1 to 16: one keeps a tile's block coefficients the same across the
    /// workgroup (best on llvmpipe), more fill a GPU's warps.
    pub fn with_tiles_per_group(
        device: &wgpu::Device,
        _queue: &wgpu::Queue,
        model: &Model,
        env: &Environment,
        tiles_per_group: u32,
    ) -> Result<Relighter, RenderError> {
        if !(1..=16).contains(&tiles_per_group) {
            return Err(RenderError::BadParameter(format!(
                "tiles per workgroup {tiles_per_group} (1 to 16)"
            )));
        }
        validate_model(model)?;
        // wgpu keeps one device-lost callback per device: this one records why, and every
        // later call returns that as [`RenderError::DeviceLost`]. On a device that is already
        // lost, wgpu calls it at the next poll.
        let lost: Arc<Mutex<Option<String>>> = Arc::default();
        let flag = Arc::clone(&lost);
        device.set_device_lost_callback(move |reason, msg| {
            let why = match reason {
                wgpu::DeviceLostReason::Destroyed => "the device was destroyed",
                _ => "the device was lost (driver reset or GPU removed)",
            };
            let text = if msg.is_empty() {
                why.to_string()
            } else {
                format!("{why}: {msg}")
            };
            if let Ok(mut l) = flag.lock() {
                *l = Some(text);
            }
        });
        let _ = device.poll(wgpu::PollType::Poll);
        if let Some(why) = lost.lock().ok().and_then(|l| l.clone()) {
            return Err(RenderError::DeviceLost(why));
        }
        let built = scoped(device, "building the relighter", || {
            Self::build(device, model, env, tiles_per_group)
        });
        let _ = device.poll(wgpu::PollType::Poll);
        if let Some(why) = lost.lock().ok().and_then(|l| l.clone()) {
            return Err(RenderError::DeviceLost(why));
        }
        let mut r = built?;
        r.lost = lost;
        Ok(r)
    }

    /// The device-lost error, if the device-lost callback has fired.
    fn lost_error(&self) -> Option<RenderError> {
        let why = self.lost.lock().ok()?.clone()?;
        Some(RenderError::DeviceLost(why))
    }

    /// Fails with [`RenderError::DeviceLost`] when the device is known to be lost. The
    /// non-blocking poll runs wgpu's maintenance, which calls the callback of a destroyed or
    /// lost device.
    fn alive(&self, device: &wgpu::Device) -> Result<(), RenderError> {
        let _ = device.poll(wgpu::PollType::Poll);
        match self.lost_error() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// `r`, with an error replaced by the device-lost error when the device was lost (a lost
    /// device makes every call fail with a less telling message).
    fn or_lost<T>(
        &self,
        device: &wgpu::Device,
        r: Result<T, RenderError>,
    ) -> Result<T, RenderError> {
        r.map_err(|e| {
            let _ = device.poll(wgpu::PollType::Poll);
            self.lost_error().unwrap_or(e)
        })
    }

    /// Makes the next frame run every stage, as if nothing of the last frame could be reused.
    /// For timing: repeating a frame with the same parameters otherwise only re-runs the
    /// output copy (see [`FrameStats::stages_run`]).
    pub fn invalidate(&mut self) {
        self.light_key = None;
        self.image_key = None;
    }

    /// Uploads a new environment (two buffers, energies and radiances; counted by
    /// [`buffer_writes`](Self::buffer_writes)).
    pub fn set_environment(
        &mut self,
        device: &wgpu::Device,
        _queue: &wgpu::Queue,
        env: &Environment,
    ) -> Result<(), RenderError> {
        self.alive(device)?;
        let r = self.upload_environment(device, env);
        self.or_lost(device, r)
    }

    fn upload_environment(
        &mut self,
        device: &wgpu::Device,
        env: &Environment,
    ) -> Result<(), RenderError> {
        let targets = EnvTargets {
            frame: &self.frame_buf,
            l_energy: &self.l_energy,
            seam: &self.seam,
            out: &self.out,
            display: &self.display,
            env_pixels: &self.env_pixels,
            n_env_pixels: self.n_env_pixels,
        };
        let limit = Limits::of(device).bind;
        let bufs = scoped(device, "uploading the environment", || {
            env_buffers(device, &self.pipelines, &targets, env, limit)
        })?;
        self.writes += 2;
        self.bytes_written += bufs._buffers.iter().map(|b| b.size()).sum::<u64>();
        self.env = bufs;
        self.light_key = None;
        self.image_key = None;
        Ok(())
    }

    fn write(&mut self, queue: &wgpu::Queue, buf_is_blocks: bool, data: &[u8]) {
        let buf = if buf_is_blocks {
            &self.blocks_buf
        } else {
            &self.frame_buf
        };
        queue.write_buffer(buf, 0, data);
        self.writes += 1;
        self.bytes_written += data.len() as u64;
    }

    /// The display texture: `Rgba8Unorm` holding sRGB-encoded values (each frame copies them
    /// in from the buffer pass 3 writes), usable as `TEXTURE_BINDING` and `COPY_SRC`. Its default view is
    /// what egui-wgpu 0.37 expects of a native texture (gamma-encoded, not sRGB-aware).
    pub fn output_texture(&self) -> &wgpu::Texture {
        &self.texture
    }

    /// A view of the display texture as `Rgba8UnormSrgb`, so that sampling returns linear
    /// values (for renderers that blend in linear space; egui wants the default view).
    pub fn output_view_srgb(&self) -> wgpu::TextureView {
        self.texture.create_view(&wgpu::TextureViewDescriptor {
            label: Some("display (sRGB view)"),
            format: Some(wgpu::TextureFormat::Rgba8UnormSrgb),
            usage: Some(wgpu::TextureUsages::TEXTURE_BINDING),
            ..Default::default()
        })
    }

    /// Host → GPU uploads since [`new`](Self::new): every `queue.write_buffer` (one per frame
    /// for the uniform, one more when the truncation changes) and the two environment
    /// buffers of each [`set_environment`](Self::set_environment).
    pub fn buffer_writes(&self) -> u64 {
        self.writes
    }

    /// Bytes of the uploads counted by [`buffer_writes`](Self::buffer_writes).
    pub fn bytes_written(&self) -> u64 {
        self.bytes_written
    }

    /// Number of storage chunks the model was split into, `(W, U)`.
    pub fn chunks(&self) -> (usize, usize) {
        (self.w_chunks.len(), self.u_chunks.len())
    }

    /// Bytes the pass-3 `surface` dispatches move per frame with the current truncation: the
    /// kept `U` rows, the slot table and the image writes (for bandwidth figures).
    pub fn surface_bytes(&self) -> u64 {
        let u: u64 = self
            .model_blocks
            .iter()
            .zip(&self.keep)
            .map(|(b, &k)| b.p as u64 * k as u64 * 4)
            .sum();
        let slots = self.slots_buf.size();
        u + 2 * slots
    }

    /// Bytes the pass-2 `block_coeffs` dispatches move per frame with the current truncation:
    /// the kept rows of `W` and their coefficient writes (for bandwidth figures).
    pub fn block_bytes(&self) -> u64 {
        let rows: u64 = self.keep.iter().map(|&k| k as u64).sum();
        rows * (self.n_global as u64 * 4 + 16)
    }
}
