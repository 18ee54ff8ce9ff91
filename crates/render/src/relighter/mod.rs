//! The GPU relighter: pipelines and buffers of the three passes and the output pass (DESIGN §7).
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

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bake::cubemap::Cubemap;
use compress::Model;

use crate::env::Environment;
use crate::error::RenderError;
use crate::shaders;
use crate::validate::{cost_with_keep, keep_counts_of, validate_model};
use crate::{FrameParams, Image};

mod layout;
mod wgpu_util;

use layout::{FrameUniform, GpuBlock, GpuEnvPixel, PackedU, pack_u, pack_w};
use wgpu_util::{
    bind, bind_with, dispatch, module, pipeline, pipeline_with, read_mapped, scoped, storage,
    too_large, wait, zeroed,
};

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

/// Uploads each non-empty packed chunk's tile table and floats into two storage buffers (each
/// checked against the binding limit) and binds them with `make_bind(tiles, data)`.
fn upload_chunks(
    device: &wgpu::Device,
    name: &str,
    packed: Vec<layout::Packed>,
    usage: wgpu::BufferUsages,
    bind_limit: u64,
    make_bind: impl Fn(&wgpu::Buffer, &wgpu::Buffer) -> wgpu::BindGroup,
) -> Result<Vec<Chunk>, RenderError> {
    let mut chunks = Vec::new();
    for (i, c) in packed.into_iter().enumerate() {
        if c.tiles.is_empty() {
            continue;
        }
        let tiles = storage(
            device,
            &format!("{name} tiles {i}"),
            bytemuck::cast_slice(&c.tiles),
            usage,
            bind_limit,
        )?;
        let data = storage(
            device,
            &format!("{name} chunk {i}"),
            bytemuck::cast_slice(&c.data),
            usage,
            bind_limit,
        )?;
        chunks.push(Chunk {
            tiles: c.tiles.len() as u32,
            bind: make_bind(&tiles, &data),
            _buffers: [tiles, data],
        });
    }
    Ok(chunks)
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
        queue: &wgpu::Queue,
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
            Self::build(device, queue, model, env, tiles_per_group)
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

    fn build(
        device: &wgpu::Device,
        _queue: &wgpu::Queue,
        model: &Model,
        env: &Environment,
        tiles_per_group: u32,
    ) -> Result<Relighter, RenderError> {
        let limits = device.limits();
        let bind_limit = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        // Float offsets inside a chunk are u32.
        let chunk_floats = (bind_limit / 4).min(u32::MAX as u64) as usize;
        let (width, height) = (model.width, model.height);
        let max_tex = limits.max_texture_dimension_2d;
        if width > max_tex || height > max_tex {
            return Err(too_large(
                format!("output texture {width}×{height}"),
                width.max(height) as u64,
                max_tex as u64,
            ));
        }
        let pixels = width as usize * height as usize;
        let n_global = model.n_global as usize;
        let lights = model.lights();
        let su = wgpu::BufferUsages::empty();

        // Pass 2 reads L_g through a uniform binding of LG_UNIFORM_BYTES where it fits.
        let lg_uniform = n_global as u64 * 16 <= LG_UNIFORM_BYTES
            && limits.max_uniform_buffer_binding_size >= LG_UNIFORM_BYTES
            && bind_limit >= LG_UNIFORM_BYTES;
        let tiles_constant = [("TILES_PER_GROUP", tiles_per_group as f64)];
        // Pass 1's projection without barriers on a CPU adapter (`project_serial`).
        let project_serial = device.adapter_info().device_type == wgpu::DeviceType::Cpu;
        let pipelines = {
            let f32_atomic = device
                .features()
                .contains(wgpu::Features::SHADER_FLOAT32_ATOMIC);
            let light_src = if f32_atomic {
                shaders::LIGHT_F32_ATOMIC
            } else {
                shaders::LIGHT
            };
            let light = module(device, "light.wgsl", light_src);
            let blocks = module(device, "blocks.wgsl", shaders::BLOCKS);
            let pix = module(device, "pixels.wgsl", shaders::PIXELS);
            let tm = module(device, "tonemap.wgsl", shaders::TONEMAP);
            Pipelines {
                splat: pipeline(device, &light, "splat"),
                normalize: pipeline(device, &light, "normalize"),
                project: pipeline(
                    device,
                    &light,
                    if project_serial {
                        "project_serial"
                    } else {
                        "project"
                    },
                ),
                coeffs: pipeline_with(
                    device,
                    &blocks,
                    if lg_uniform {
                        "block_coeffs"
                    } else {
                        "block_coeffs_storage"
                    },
                    &tiles_constant,
                ),
                surface: pipeline_with(device, &pix, "surface", &tiles_constant),
                background: pipeline(device, &pix, "background"),
                tonemap: pipeline(device, &tm, "tonemap"),
            }
        };

        // Pass 1 data: V_g as l × ⌈N/4⌉ vec4s (4 consecutive basis vectors per vec4, N padded
        // with zero columns) and the bake texels' solid angles.
        let quads = n_global.div_ceil(4);
        let mut basis_t = vec![0.0f32; lights * quads * 4];
        for j in 0..lights {
            basis_t[j * quads * 4..j * quads * 4 + n_global]
                .copy_from_slice(&model.basis[j * n_global..(j + 1) * n_global]);
        }
        let basis_buf = storage(
            device,
            "basis (V_g)",
            bytemuck::cast_slice(&basis_t),
            su,
            bind_limit,
        )?;
        drop(basis_t);
        let cube = Cubemap::new(model.cube as usize);
        let solid: Vec<f32> = cube.solid_angles().iter().map(|&w| w as f32).collect();
        let solid_buf = storage(
            device,
            "solid_angle",
            bytemuck::cast_slice(&solid),
            su,
            bind_limit,
        )?;
        let seam = storage(
            device,
            "seam table",
            bytemuck::cast_slice(&crate::env::seam_table(&cube)),
            su,
            bind_limit,
        )?;
        let l_energy = zeroed(
            device,
            "l_energy",
            (3 * lights * 4) as u64,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            bind_limit,
        )?;
        let lg = zeroed(
            device,
            "lg",
            if lg_uniform {
                LG_UNIFORM_BYTES
            } else {
                n_global as u64 * 16
            },
            if lg_uniform {
                wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::UNIFORM
            } else {
                wgpu::BufferUsages::STORAGE
            },
            bind_limit,
        )?;
        let light_buf = zeroed(
            device,
            "light (bake cubemap radiance)",
            (lights * 16) as u64,
            wgpu::BufferUsages::STORAGE,
            bind_limit,
        )?;
        let frame_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        // Blocks, coefficient offsets, keep = n.
        let mut gpu_blocks = Vec::with_capacity(model.blocks.len());
        let mut c_total = 0u64;
        for b in &model.blocks {
            gpu_blocks.push(GpuBlock {
                n: b.n,
                keep: b.n,
                c_offset: c_total as u32,
                p: b.p,
            });
            c_total += b.n as u64;
            if c_total > u32::MAX as u64 {
                return Err(too_large(
                    "coefficient table",
                    c_total * 16,
                    u32::MAX as u64,
                ));
            }
        }
        let blocks_buf = storage(
            device,
            "blocks",
            bytemuck::cast_slice(&gpu_blocks),
            wgpu::BufferUsages::COPY_DST,
            bind_limit,
        )?;
        let coeffs = zeroed(
            device,
            "coeffs",
            c_total * 16,
            wgpu::BufferUsages::STORAGE,
            bind_limit,
        )?;

        let (w_packed, row_block) = pack_w(model, chunk_floats, bind_limit)?;
        let row_block_buf = storage(
            device,
            "row_block",
            bytemuck::cast_slice(&row_block),
            su,
            bind_limit,
        )?;

        let PackedU {
            chunks: u_packed,
            slots,
            mut covered,
        } = pack_u(model, chunk_floats, bind_limit)?;
        let slots_buf = storage(
            device,
            "slots",
            bytemuck::cast_slice(&slots),
            su,
            bind_limit,
        )?;

        let mut env_px = Vec::new();
        for (i, &m) in model.mask.iter().enumerate() {
            if m == 0 {
                covered[i] = true;
                env_px.push(GpuEnvPixel {
                    dir: model.normal[i],
                    pixel: i as u32,
                });
            }
        }
        let clear_out = covered.iter().any(|c| !c);
        let env_pixels = storage(
            device,
            "env_pixels",
            bytemuck::cast_slice(&env_px),
            su,
            bind_limit,
        )?;
        let out = zeroed(
            device,
            "linear image",
            pixels as u64 * 16,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            bind_limit,
        )?;

        // Opaque black everywhere: pixels no pass writes show that, as the tone map of a
        // linear 0 would.
        let pitch = display_pitch(width);
        let black = vec![0xff00_0000u32; pitch as usize * height as usize];
        let display = storage(
            device,
            "display values",
            bytemuck::cast_slice(&black),
            wgpu::BufferUsages::COPY_SRC,
            bind_limit,
        )?;
        drop(black);
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("display"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::COPY_DST
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[wgpu::TextureFormat::Rgba8UnormSrgb],
        });
        let tonemap_bind = bind(
            device,
            "tonemap",
            &pipelines.tonemap,
            &[(0, &frame_buf), (1, &out), (9, &display)],
        );

        let normalize_bind = bind(
            device,
            "normalize",
            &pipelines.normalize,
            &[
                (0, &frame_buf),
                (3, &l_energy),
                (5, &solid_buf),
                (7, &light_buf),
            ],
        );
        let project_bind = bind(
            device,
            "project",
            &pipelines.project,
            &[(0, &frame_buf), (4, &basis_buf), (6, &lg), (7, &light_buf)],
        );
        let w_chunks = upload_chunks(device, "w", w_packed, su, bind_limit, |tiles, data| {
            let common: [(u32, &wgpu::Buffer); 6] = [
                (0, &frame_buf),
                (1, &blocks_buf),
                (2, tiles),
                (3, data),
                (5, &coeffs),
                (6, &row_block_buf),
            ];
            let lg_entry = if lg_uniform {
                (7, lg.as_entire_binding())
            } else {
                (4, lg.as_entire_binding())
            };
            bind_with(
                device,
                "block_coeffs",
                &pipelines.coeffs,
                &common,
                vec![lg_entry],
            )
        })?;
        let u_chunks = upload_chunks(device, "u", u_packed, su, bind_limit, |tiles, data| {
            bind(
                device,
                "surface",
                &pipelines.surface,
                &[
                    (0, &frame_buf),
                    (1, &blocks_buf),
                    (2, tiles),
                    (3, data),
                    (4, &coeffs),
                    (5, &slots_buf),
                    (6, &out),
                    (9, &display),
                ],
            )
        })?;

        let timestamps = device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
            .then(|| Timestamps {
                set: device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("frame timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count: 2 * STAGES.len() as u32,
                }),
                resolve: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamp resolve"),
                    size: 16 * STAGES.len() as u64,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamp readback"),
                    size: 16 * STAGES.len() as u64,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                period_ns: 0.0,
            });

        let env_bufs = Self::env_buffers(
            device,
            &pipelines,
            &frame_buf,
            [&l_energy, &seam],
            [&out, &display],
            &env_pixels,
            env_px.len() as u32,
            env,
            bind_limit,
        )?;

        let keep: Vec<u32> = model.blocks.iter().map(|b| b.n).collect();
        Ok(Relighter {
            width,
            height,
            cube_r: model.cube,
            n_global: model.n_global,
            lights: lights as u32,
            active_pixels: model.active_pixels(),
            max_groups: limits.max_compute_workgroups_per_dimension,
            tiles_per_group,
            project_serial,
            model_blocks: model.blocks.clone(),
            sigma: model.sigma.clone(),
            gpu_blocks,
            accuracy: None,
            cost_total: model.cost_total(),
            keep,
            pipelines,
            frame_buf,
            blocks_buf,
            l_energy,
            seam,
            out,
            slots_buf,
            env_pixels,
            n_env_pixels: env_px.len() as u32,
            normalize_bind,
            project_bind,
            w_chunks,
            u_chunks,
            env: env_bufs,
            tonemap_bind,
            display,
            texture,
            clear_out,
            light_key: None,
            image_key: None,
            timestamps,
            writes: 0,
            bytes_written: 0,
            lost: Arc::default(),
            _keep_alive: vec![basis_buf, solid_buf, lg, coeffs, row_block_buf, light_buf],
        })
    }

    #[expect(
        clippy::too_many_arguments,
        reason = "internal helper shared by new and set_environment"
    )]
    fn env_buffers(
        device: &wgpu::Device,
        pipelines: &Pipelines,
        frame_buf: &wgpu::Buffer,
        [l_energy, seam]: [&wgpu::Buffer; 2],
        [out, display]: [&wgpu::Buffer; 2],
        env_pixels: &wgpu::Buffer,
        n_env_pixels: u32,
        env: &Environment,
        limit: u64,
    ) -> Result<EnvBuffers, RenderError> {
        let cube = env.cube();
        let su = wgpu::BufferUsages::empty();
        let vec4 = |v: &[[f64; 3]]| -> Vec<[f32; 4]> {
            v.iter()
                .map(|x| [x[0] as f32, x[1] as f32, x[2] as f32, 0.0])
                .collect()
        };
        let energy_buf = storage(
            device,
            "env energy",
            bytemuck::cast_slice(&vec4(env.energies())),
            su,
            limit,
        )?;
        let rad_buf = storage(
            device,
            "env radiance",
            bytemuck::cast_slice(&vec4(env.radiances())),
            su,
            limit,
        )?;
        let splat_bind = bind(
            device,
            "splat",
            &pipelines.splat,
            &[(0, frame_buf), (2, &energy_buf), (3, l_energy), (8, seam)],
        );
        let background_bind = (n_env_pixels > 0).then(|| {
            bind(
                device,
                "background",
                &pipelines.background,
                &[
                    (0, frame_buf),
                    (6, out),
                    (7, env_pixels),
                    (8, &rad_buf),
                    (9, display),
                ],
            )
        });
        Ok(EnvBuffers {
            r: cube.r() as u32,
            texels: cube.lights() as u32,
            splat_bind,
            background_bind,
            _buffers: [energy_buf, rad_buf],
        })
    }

    /// Makes the next frame run every stage, as if nothing of the last frame could be reused.
    /// For timing: repeating a frame with the same parameters otherwise only re-runs the
    /// output copy (see [`FrameStats::stages_run`]).
    pub fn invalidate(&mut self) {
        self.light_key = None;
        self.image_key = None;
    }

    /// Uploads a new environment (two buffers, energies and radiances; counted by [`buffer_writes`](Self::buffer_writes)).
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
        let limits = device.limits();
        let limit = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let bufs = scoped(device, "uploading the environment", || {
            Self::env_buffers(
                device,
                &self.pipelines,
                &self.frame_buf,
                [&self.l_energy, &self.seam],
                [&self.out, &self.display],
                &self.env_pixels,
                self.n_env_pixels,
                env,
                limit,
            )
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

    /// Encodes and submits one frame (pass 1 splat + project, pass 2, pass 3 surface +
    /// background, tone map) and waits for it. A frame whose only change is the rotation
    /// uploads one 96-byte uniform.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
    ) -> Result<FrameStats, RenderError> {
        self.alive(device)?;
        let r = self.render_frame(device, queue, params);
        self.or_lost(device, r)
    }

    fn render_frame(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
    ) -> Result<FrameStats, RenderError> {
        params.check()?;
        if params.accuracy != self.accuracy {
            self.keep = keep_counts_of(&self.model_blocks, &self.sigma, params.accuracy);
            self.cost_total = cost_with_keep(&self.model_blocks, self.n_global, &self.keep);
            for (g, &k) in self.gpu_blocks.iter_mut().zip(&self.keep) {
                g.keep = k;
            }
            let bytes = bytemuck::cast_slice(&self.gpu_blocks).to_vec();
            if !bytes.is_empty() {
                scoped(device, "uploading the block table", || {
                    self.write(queue, true, &bytes);
                    Ok(())
                })?;
            }
            self.accuracy = params.accuracy;
        }
        let rot = params.rotation();
        let col = |v: glam::DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
        let uniform = FrameUniform {
            rot: [col(rot.x_axis), col(rot.y_axis), col(rot.z_axis)],
            cube_r: self.cube_r,
            env_r: self.env.r,
            env_texels: self.env.texels,
            n_global: self.n_global,
            lights: self.lights,
            width: self.width,
            height: self.height,
            exposure: crate::tonemap::exposure_scale(params.exposure_ev),
            tonemap: params.tonemap.code(),
            display_pitch: display_pitch(self.width),
            pad: [0; 2],
        };
        scoped(device, "uploading the frame uniform", || {
            self.write(queue, false, bytemuck::bytes_of(&uniform));
            Ok(())
        })?;

        // What this frame can reuse of the last one: the first stage to run.
        let rot_key = [
            params.yaw_deg.to_bits(),
            params.pitch_deg.to_bits(),
            params.roll_deg.to_bits(),
        ];
        let image_key = (rot_key, params.accuracy.map(f32::to_bits));
        let first = if self.image_key == Some(image_key) {
            4
        } else if self.light_key == Some(rot_key) {
            1
        } else {
            0
        };
        let (index, started) = scoped(device, "rendering a frame", || {
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
            if first == 0 {
                enc.clear_buffer(&self.l_energy, 0, None);
            }
            if self.clear_out && first < 4 {
                enc.clear_buffer(&self.out, 0, None);
            }
            let ts = self.timestamps.as_ref();
            for stage in first..STAGES.len() {
                self.encode_stage(&mut enc, stage, ts.map(|t| &t.set), first == 4);
            }
            if let Some(t) = ts {
                let n = 2 * (STAGES.len() - first) as u32;
                enc.resolve_query_set(
                    &t.set,
                    2 * first as u32..2 * STAGES.len() as u32,
                    &t.resolve,
                    0,
                );
                enc.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, n as u64 * 8);
            }
            let started = Instant::now();
            Ok((queue.submit([enc.finish()]), started))
        })?;
        wait(device, index)?;
        let wall_ms = started.elapsed().as_secs_f64() * 1e3;
        let pass_ms = match &mut self.timestamps {
            Some(t) => {
                if t.period_ns == 0.0 {
                    t.period_ns = queue.get_timestamp_period() as f64;
                }
                let ms = t.period_ns * 1e-6;
                // The stamps of stages first.. (the others did not run this frame).
                let stamps: Vec<u64> =
                    read_mapped(device, &t.readback, |b| bytemuck::cast_slice(b).to_vec())?;
                let mut out = [0.0; 5];
                for (i, o) in out.iter_mut().enumerate().skip(first) {
                    let k = 2 * (i - first);
                    *o = stamps[k + 1].saturating_sub(stamps[k]) as f64 * ms;
                }
                let last = 2 * (STAGES.len() - first) - 1;
                let total = stamps[last].saturating_sub(stamps[0]) as f64 * ms;
                Some((total, out))
            }
            None => None,
        };
        self.light_key = Some(rot_key);
        self.image_key = Some(image_key);
        let cost_total = self.cost_total;
        let mut stages_run = [false; 5];
        stages_run[first..].fill(true);
        Ok(FrameStats {
            gpu_ms: pass_ms.map(|p| p.0),
            pass_ms: pass_ms.map(|p| p.1),
            wall_ms,
            cost_per_pixel: cost_total as f64 / self.active_pixels.max(1) as f64,
            cost_total,
            bases_used: self.keep.iter().map(|&k| k as u64).sum(),
            stages_run,
        })
    }

    /// Records stage `stage` of [`STAGES`] into `enc`, with its timestamp pair in `ts` where
    /// given: a compute pass, or for the output the copy of the display values into the
    /// texture between two passes that hold the timestamps, the first of which runs the tone
    /// map of the whole linear image when `retone` (pass 3 did not run this frame).
    fn encode_stage(
        &self,
        enc: &mut wgpu::CommandEncoder,
        stage: usize,
        ts: Option<&wgpu::QuerySet>,
        retone: bool,
    ) {
        let stamp = |begin: bool, end: bool| wgpu::ComputePassDescriptor {
            label: Some(STAGES[stage]),
            timestamp_writes: ts.map(|set| wgpu::ComputePassTimestampWrites {
                query_set: set,
                beginning_of_pass_write_index: begin.then_some(2 * stage as u32),
                end_of_pass_write_index: end.then_some(2 * stage as u32 + 1),
            }),
        };
        if stage == 4 {
            if ts.is_some() || retone {
                let mut pass = enc.begin_compute_pass(&stamp(true, false));
                if retone {
                    pass.set_pipeline(&self.pipelines.tonemap);
                    pass.set_bind_group(0, &self.tonemap_bind, &[]);
                    pass.dispatch_workgroups(self.width.div_ceil(8), self.height.div_ceil(8), 1);
                }
            }
            self.encode_output_copy(enc);
            if ts.is_some() {
                enc.begin_compute_pass(&stamp(false, true));
            }
            return;
        }
        if ts.is_none() && self.stage_is_empty(stage) {
            return;
        }
        let mut pass = enc.begin_compute_pass(&stamp(true, true));
        self.encode_pass(&mut pass, stage);
    }

    /// Whether stage `stage` records no work: the background stage of a model with no pixel
    /// that sees the environment.
    fn stage_is_empty(&self, stage: usize) -> bool {
        stage == 3 && self.env.background_bind.is_none()
    }

    /// Copies the display values into the display texture.
    fn encode_output_copy(&self, enc: &mut wgpu::CommandEncoder) {
        enc.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: &self.display,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(display_pitch(self.width) * 4),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Records compute stage `stage` (0 to 3) of [`STAGES`] into `pass`.
    fn encode_pass(&self, pass: &mut wgpu::ComputePass<'_>, stage: usize) {
        let max = self.max_groups;
        match stage {
            0 => {
                pass.set_pipeline(&self.pipelines.splat);
                pass.set_bind_group(0, &self.env.splat_bind, &[]);
                dispatch(pass, splat_invocations(self.env.r).div_ceil(64), max);
                pass.set_pipeline(&self.pipelines.normalize);
                pass.set_bind_group(0, &self.normalize_bind, &[]);
                dispatch(pass, self.lights.div_ceil(64), max);
                pass.set_pipeline(&self.pipelines.project);
                pass.set_bind_group(0, &self.project_bind, &[]);
                let groups = if self.project_serial {
                    self.n_global.div_ceil(4).div_ceil(8)
                } else {
                    self.n_global.div_ceil(4)
                };
                dispatch(pass, groups, max);
            }
            1 => {
                pass.set_pipeline(&self.pipelines.coeffs);
                for c in &self.w_chunks {
                    pass.set_bind_group(0, &c.bind, &[]);
                    dispatch(pass, c.tiles.div_ceil(self.tiles_per_group), max);
                }
            }
            2 => {
                pass.set_pipeline(&self.pipelines.surface);
                for c in &self.u_chunks {
                    pass.set_bind_group(0, &c.bind, &[]);
                    dispatch(pass, c.tiles.div_ceil(self.tiles_per_group), max);
                }
            }
            3 => {
                if let Some(bg) = &self.env.background_bind {
                    pass.set_pipeline(&self.pipelines.background);
                    pass.set_bind_group(0, bg, &[]);
                    dispatch(pass, self.n_env_pixels.div_ceil(64), max);
                }
            }
            _ => {}
        }
    }

    /// Wall time (submit → done, milliseconds, the minimum over `reps`) of each stage of
    /// [`STAGES`] submitted on its own, after one full frame with `params`. Unlike per-pass
    /// timestamps, this is meaningful on every adapter (lavapipe's timestamps do not bracket
    /// the work of a pass); on a hardware GPU it includes the submission overhead. A stage
    /// that records no work (the background of a model without background pixels) is not
    /// submitted and reads 0.
    pub fn profile_stages(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
    ) -> Result<[f64; 5], RenderError> {
        let start = Instant::now();
        self.profile_stages_with_clock(device, queue, params, reps, &mut || {
            start.elapsed().as_secs_f64() * 1e3
        })
    }

    /// [`profile_stages`](Self::profile_stages) with another clock (milliseconds): the
    /// minimum over `reps` of `clock()` after the stage is done minus `clock()` before its
    /// submission. On a CPU adapter shared with other processes, the process's CPU time
    /// measures the work independently of the load.
    pub fn profile_stages_with_clock(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
        clock: &mut dyn FnMut() -> f64,
    ) -> Result<[f64; 5], RenderError> {
        self.alive(device)?;
        let r = self.profile_stages_inner(device, queue, params, reps, clock);
        self.or_lost(device, r)
    }

    fn profile_stages_inner(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
        clock: &mut dyn FnMut() -> f64,
    ) -> Result<[f64; 5], RenderError> {
        self.render(device, queue, params)?;
        let mut best = [f64::MAX; 5];
        for (stage, b) in best.iter_mut().enumerate() {
            if self.stage_is_empty(stage) {
                // Nothing to submit: the stage costs nothing in a frame.
                *b = 0.0;
                continue;
            }
            for _ in 0..reps.max(1) {
                let (index, started) = scoped(device, "profiling a stage", || {
                    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some(STAGES[stage]),
                    });
                    if stage == 0 {
                        enc.clear_buffer(&self.l_energy, 0, None);
                    }
                    self.encode_stage(&mut enc, stage, None, false);
                    let cmd = enc.finish();
                    let started = clock();
                    Ok((queue.submit([cmd]), started))
                })?;
                wait(device, index)?;
                *b = b.min(clock() - started);
            }
        }
        Ok(best)
    }

    fn copy_out(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        size: u64,
        encode: impl FnOnce(&mut wgpu::CommandEncoder, &wgpu::Buffer),
    ) -> Result<wgpu::Buffer, RenderError> {
        let staging = scoped(device, "reading the image back", || {
            let staging = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
            encode(&mut enc, &staging);
            let index = queue.submit([enc.finish()]);
            Ok((staging, index))
        })
        .and_then(|(s, index)| wait(device, index).map(|_| s))?;
        Ok(staging)
    }

    /// The last frame's linear RGB image (before exposure and tone map).
    pub fn read_linear(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<Image, RenderError> {
        self.alive(device)?;
        let r = self.read_linear_inner(device, queue);
        self.or_lost(device, r)
    }

    fn read_linear_inner(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<Image, RenderError> {
        let size = self.out.size();
        let staging = self.copy_out(device, queue, size, |enc, staging| {
            enc.copy_buffer_to_buffer(&self.out, 0, staging, 0, size);
        })?;
        let p = self.width as usize * self.height as usize;
        let rgb = read_mapped(device, &staging, |b| {
            let v: &[[f32; 4]] = bytemuck::cast_slice(b);
            v[..p].iter().map(|x| [x[0], x[1], x[2]]).collect()
        })?;
        Ok(Image {
            width: self.width,
            height: self.height,
            rgb,
        })
    }

    /// The last frame after exposure, tone map and sRGB: RGBA8, row 0 at the top.
    pub fn read_display(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<Vec<u8>, RenderError> {
        self.alive(device)?;
        let r = self.read_display_inner(device, queue);
        self.or_lost(device, r)
    }

    fn read_display_inner(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<Vec<u8>, RenderError> {
        let row = self.width * 4;
        let padded = row.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let size = padded as u64 * self.height as u64;
        let staging = self.copy_out(device, queue, size, |enc, staging| {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &self.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: staging,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(padded),
                        rows_per_image: Some(self.height),
                    },
                },
                wgpu::Extent3d {
                    width: self.width,
                    height: self.height,
                    depth_or_array_layers: 1,
                },
            );
        })?;
        read_mapped(device, &staging, |b| {
            let mut out = Vec::with_capacity((row * self.height) as usize);
            for y in 0..self.height as usize {
                let start = y * padded as usize;
                out.extend_from_slice(&b[start..start + row as usize]);
            }
            out
        })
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
