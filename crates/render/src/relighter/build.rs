//! Building a [`Relighter`], one step per function: check the output size, compile the
//! pipelines, upload the model ([`super::model_buffers`]) and the output buffers, bind them,
//! and upload the environment ([`super::env_upload`]).

use compress::Model;

use super::env_upload::{EnvTargets, env_buffers};
use super::layout::{FrameUniform, GpuEnvPixel};
use super::model_buffers::{
    BOUND_ONLY, BlockTable, LightBuffers, PackedModel, upload_u_chunks, upload_w_chunks,
};
use super::wgpu_util::{Limits, bind, module, pipeline, pipeline_with, storage, too_large, zeroed};
use super::{LG_UNIFORM_BYTES, Pipelines, Relighter, STAGES, Timestamps, display_pitch};
use crate::env::Environment;
use crate::error::RenderError;
use crate::shaders;

/// Fails when the model's image is larger than the device's largest 2-D texture.
fn check_output_size(device: &wgpu::Device, model: &Model) -> Result<(), RenderError> {
    let (width, height) = (model.width, model.height);
    let max_tex = device.limits().max_texture_dimension_2d;
    if width > max_tex || height > max_tex {
        return Err(too_large(
            format!("output texture {width}×{height}"),
            width.max(height) as u64,
            max_tex as u64,
        ));
    }
    Ok(())
}

/// Whether pass 2 reads `L_g` through a uniform binding of [`LG_UNIFORM_BYTES`] (where `N`
/// and the device allow it) rather than from storage.
fn lg_in_uniform(device: &wgpu::Device, limits: Limits, n_global: usize) -> bool {
    n_global as u64 * 16 <= LG_UNIFORM_BYTES
        && device.limits().max_uniform_buffer_binding_size >= LG_UNIFORM_BYTES
        && limits.bind >= LG_UNIFORM_BYTES
}

impl Pipelines {
    /// Compiles the shaders: pass 1 with float atomics where the device has them and its
    /// barrier-free projection on a CPU adapter (`project_serial`), pass 2 reading `L_g` from
    /// a uniform when `lg_uniform`, passes 2 and 3 with `tiles_per_group` tiles a workgroup;
    /// `gather` (a model whose `V_g` selects lit lights) projects by `project_gather`.
    fn new(
        device: &wgpu::Device,
        lg_uniform: bool,
        tiles_per_group: u32,
        project_serial: bool,
        gather: bool,
    ) -> Self {
        let tiles_constant = [("TILES_PER_GROUP", tiles_per_group as f64)];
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
        let project = if gather {
            "project_gather"
        } else if project_serial {
            "project_serial"
        } else {
            "project"
        };
        let coeffs = if lg_uniform {
            "block_coeffs"
        } else {
            "block_coeffs_storage"
        };
        Pipelines {
            splat: pipeline(device, &light, "splat"),
            normalize: pipeline(device, &light, "normalize"),
            project: pipeline(device, &light, project),
            coeffs: pipeline_with(device, &blocks, coeffs, &tiles_constant),
            surface: pipeline_with(device, &pix, "surface", &tiles_constant),
            background: pipeline(device, &pix, "background"),
            tonemap: pipeline(device, &tm, "tonemap"),
        }
    }
}

/// The 96-byte frame uniform, written once per frame.
fn frame_buffer(device: &wgpu::Device) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("frame"),
        size: std::mem::size_of::<FrameUniform>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Where a frame ends up: the linear image, the display values and texture, and the
/// background pixels (those that see the environment) pass 3 writes from it.
struct Output {
    env_pixels: wgpu::Buffer,
    n_env_pixels: u32,
    /// Some pixel is written by no pass, so every frame clears the linear image first.
    clear_out: bool,
    out: wgpu::Buffer,
    display: wgpu::Buffer,
    texture: wgpu::Texture,
}

impl Output {
    /// Lists the background pixels (mask 0) and allocates the image buffers and the texture;
    /// `covered` marks the pixels some block writes.
    fn new(
        device: &wgpu::Device,
        model: &Model,
        mut covered: Vec<bool>,
        limit: u64,
    ) -> Result<Self, RenderError> {
        let (width, height) = (model.width, model.height);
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
            BOUND_ONLY,
            limit,
        )?;
        let out = zeroed(
            device,
            "linear image",
            width as u64 * height as u64 * 16,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            limit,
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
            limit,
        )?;
        drop(black);
        Ok(Self {
            env_pixels,
            n_env_pixels: env_px.len() as u32,
            clear_out,
            out,
            display,
            texture: display_texture(device, width, height),
        })
    }
}

/// The `Rgba8Unorm` texture the display values are copied into (with an sRGB view format).
fn display_texture(device: &wgpu::Device, width: u32, height: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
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
    })
}

/// The timestamp queries of a frame (a pair per stage), where the device has them.
fn timestamps(device: &wgpu::Device) -> Option<Timestamps> {
    let supported = device.features().contains(wgpu::Features::TIMESTAMP_QUERY);
    supported.then(|| Timestamps {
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
    })
}

impl Relighter {
    /// Builds the relighter of a validated model: pipelines, uploads and bind groups, in the
    /// order of the steps above.
    pub(super) fn build(
        device: &wgpu::Device,
        model: &Model,
        env: &Environment,
        tiles_per_group: u32,
    ) -> Result<Relighter, RenderError> {
        let limits = Limits::of(device);
        check_output_size(device, model)?;
        let lg_uniform = lg_in_uniform(device, limits, model.n_global as usize);
        let project_serial = device.adapter_info().device_type == wgpu::DeviceType::Cpu;
        let project_gather = !model.lit.is_empty();
        let pipelines = Pipelines::new(
            device,
            lg_uniform,
            tiles_per_group,
            project_serial,
            project_gather,
        );
        let light = LightBuffers::upload(device, model, lg_uniform, limits.bind)?;
        let frame_buf = frame_buffer(device);
        let blocks = BlockTable::upload(device, model, limits.bind)?;
        let packed = PackedModel::pack(model, device, limits)?;
        let output = Output::new(device, model, packed.covered, limits.bind)?;
        let (tonemap_bind, normalize_bind, project_bind) =
            light_and_tonemap_binds(device, &pipelines, &frame_buf, &light, &output);
        let w_chunks = upload_w_chunks(
            device,
            &pipelines,
            (&frame_buf, &blocks, &light),
            (packed.w, &packed.row_block),
            lg_uniform,
            limits.bind,
        )?;
        let u_chunks = upload_u_chunks(
            device,
            &pipelines,
            (&frame_buf, &blocks, [&output.out, &output.display]),
            (packed.u, &packed.slots),
            limits.bind,
        )?;
        let timestamps = timestamps(device);
        let targets = EnvTargets {
            frame: &frame_buf,
            l_energy: &light.l_energy,
            seam: &light.seam,
            out: &output.out,
            display: &output.display,
            env_pixels: &output.env_pixels,
            n_env_pixels: output.n_env_pixels,
        };
        let env_bufs = env_buffers(device, &pipelines, &targets, env, limits.bind)?;

        let keep: Vec<u32> = model.blocks.iter().map(|b| b.n).collect();
        Ok(Relighter {
            width: model.width,
            height: model.height,
            cube_r: model.cube,
            n_global: model.n_global,
            lights: model.lights() as u32,
            active_pixels: model.active_pixels(),
            max_groups: device.limits().max_compute_workgroups_per_dimension,
            tiles_per_group,
            project_serial,
            project_gather,
            model_blocks: model.blocks.clone(),
            sigma: model.sigma.clone(),
            gpu_blocks: blocks.gpu_blocks,
            accuracy: None,
            cost_total: model.cost_total(),
            keep,
            pipelines,
            frame_buf,
            blocks_buf: blocks.table,
            l_energy: light.l_energy,
            seam: light.seam,
            out: output.out,
            slots_buf: packed.slots,
            env_pixels: output.env_pixels,
            n_env_pixels: output.n_env_pixels,
            normalize_bind,
            project_bind,
            w_chunks,
            u_chunks,
            env: env_bufs,
            tonemap_bind,
            display: output.display,
            texture: output.texture,
            clear_out: output.clear_out,
            light_key: None,
            image_key: None,
            timestamps,
            writes: 0,
            bytes_written: 0,
            lost: Default::default(),
            _keep_alive: vec![
                light.basis,
                light.solid,
                light.lg,
                blocks.coeffs,
                packed.row_block,
                light.light,
            ],
        })
    }
}

/// The bind groups of the tone map (the whole linear image into display values) and of pass
/// 1's `normalize` and `project` steps.
fn light_and_tonemap_binds(
    device: &wgpu::Device,
    pipelines: &Pipelines,
    frame: &wgpu::Buffer,
    light: &LightBuffers,
    output: &Output,
) -> (wgpu::BindGroup, wgpu::BindGroup, wgpu::BindGroup) {
    let tonemap = bind(
        device,
        "tonemap",
        &pipelines.tonemap,
        &[(0, frame), (1, &output.out), (9, &output.display)],
    );
    let normalize = bind(
        device,
        "normalize",
        &pipelines.normalize,
        &[
            (0, frame),
            (3, &light.l_energy),
            (5, &light.solid),
            (7, &light.light),
        ],
    );
    let project = bind(
        device,
        "project",
        &pipelines.project,
        &[
            (0, frame),
            (4, &light.basis),
            (6, &light.lg),
            (7, &light.light),
        ],
    );
    (tonemap, normalize, project)
}
