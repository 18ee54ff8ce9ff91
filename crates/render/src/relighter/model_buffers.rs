//! The model on the GPU: pass 1's light buffers, the block table, and the packed `W` and `U`
//! tiles in chunks that fit one storage binding, each chunk with its bind group.

use compress::Model;
use cubemap::Cubemap;

use super::layout::{self, GpuBlock, PackedU, pack_u, pack_w};
use super::wgpu_util::{Limits, bind, bind_with, storage, too_large, zeroed};
use super::{Chunk, LG_UNIFORM_BYTES, Pipelines};
use crate::error::RenderError;

/// No extra usage: a storage buffer that is only bound.
pub(super) const BOUND_ONLY: wgpu::BufferUsages = wgpu::BufferUsages::empty();

/// Pass 1's buffers: its inputs `V_g`, the bake texels' solid angles and the seam table, and
/// its outputs, the splatted energy, the bake-cube light and `L_g`.
pub(super) struct LightBuffers {
    pub(super) basis: wgpu::Buffer,
    pub(super) solid: wgpu::Buffer,
    pub(super) seam: wgpu::Buffer,
    pub(super) l_energy: wgpu::Buffer,
    pub(super) lg: wgpu::Buffer,
    pub(super) light: wgpu::Buffer,
}

impl LightBuffers {
    /// Uploads `V_g` as `l × ⌈N/4⌉` vec4s (4 consecutive basis vectors per vec4, `N` padded
    /// with zero columns), the solid angles and seam table of the model's cubemap, and
    /// allocates the outputs (`L_g` in a uniform-capable buffer when `lg_uniform`).
    pub(super) fn upload(
        device: &wgpu::Device,
        model: &Model,
        lg_uniform: bool,
        limit: u64,
    ) -> Result<Self, RenderError> {
        let n_global = model.n_global as usize;
        let lights = model.lights();
        let quads = n_global.div_ceil(4);
        // A selection basis is uploaded as its texel indices (u32 bits, 4 per vec4) for
        // `project_gather`; a dense one as `l × ⌈N/4⌉` vec4s.
        let basis_t: Vec<f32> = if model.lit.is_empty() {
            let mut t = vec![0.0f32; lights * quads * 4];
            for j in 0..lights {
                t[j * quads * 4..j * quads * 4 + n_global]
                    .copy_from_slice(&model.basis[j * n_global..(j + 1) * n_global]);
            }
            t
        } else {
            let mut t = vec![f32::from_bits(0); quads * 4];
            for (k, &j) in model.lit.iter().enumerate() {
                t[k] = f32::from_bits(j);
            }
            t
        };
        let basis = storage(
            device,
            "basis (V_g)",
            bytemuck::cast_slice(&basis_t),
            BOUND_ONLY,
            limit,
        )?;
        drop(basis_t);
        let cube = Cubemap::new(model.cube as usize);
        let solid: Vec<f32> = cube.solid_angles().iter().map(|&w| w as f32).collect();
        let solid = storage(
            device,
            "solid_angle",
            bytemuck::cast_slice(&solid),
            BOUND_ONLY,
            limit,
        )?;
        let seam = storage(
            device,
            "seam table",
            bytemuck::cast_slice(&crate::env::seam_table(&cube)),
            BOUND_ONLY,
            limit,
        )?;
        let l_energy = zeroed(
            device,
            "l_energy",
            (3 * lights * 4) as u64,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            limit,
        )?;
        let (lg_bytes, lg_usage) = if lg_uniform {
            (
                LG_UNIFORM_BYTES,
                wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::UNIFORM,
            )
        } else {
            (n_global as u64 * 16, wgpu::BufferUsages::STORAGE)
        };
        let lg = zeroed(device, "lg", lg_bytes, lg_usage, limit)?;
        let light = zeroed(
            device,
            "light (bake cubemap radiance)",
            (lights * 16) as u64,
            wgpu::BufferUsages::STORAGE,
            limit,
        )?;
        Ok(Self {
            basis,
            solid,
            seam,
            l_energy,
            lg,
            light,
        })
    }
}

/// The block table (`keep = n` until a frame asks for an accuracy) and pass 2's coefficients.
pub(super) struct BlockTable {
    pub(super) gpu_blocks: Vec<GpuBlock>,
    pub(super) table: wgpu::Buffer,
    pub(super) coeffs: wgpu::Buffer,
}

impl BlockTable {
    /// Lays out each block's coefficient offset and uploads the table; fails when the
    /// coefficients `Σ n_i` outgrow u32 offsets.
    pub(super) fn upload(
        device: &wgpu::Device,
        model: &Model,
        limit: u64,
    ) -> Result<Self, RenderError> {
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
        let table = storage(
            device,
            "blocks",
            bytemuck::cast_slice(&gpu_blocks),
            wgpu::BufferUsages::COPY_DST,
            limit,
        )?;
        let coeffs = zeroed(
            device,
            "coeffs",
            c_total * 16,
            wgpu::BufferUsages::STORAGE,
            limit,
        )?;
        Ok(Self {
            gpu_blocks,
            table,
            coeffs,
        })
    }
}

/// The model's `W` and `U` packed into chunks (still on the host), with the tables pass 2
/// (the block of each row) and pass 3 (albedo and pixel of each slot) read.
pub(super) struct PackedModel {
    pub(super) w: Vec<layout::Packed>,
    pub(super) row_block: wgpu::Buffer,
    pub(super) u: Vec<layout::Packed>,
    pub(super) slots: wgpu::Buffer,
    /// Per pixel: whether some block writes it.
    pub(super) covered: Vec<bool>,
}

impl PackedModel {
    /// Packs `W` and `U` into tiles and chunks that fit one binding each and uploads the row
    /// and slot tables.
    pub(super) fn pack(
        model: &Model,
        device: &wgpu::Device,
        limits: Limits,
    ) -> Result<Self, RenderError> {
        let (w, row_block) = pack_w(model, limits.chunk_floats, limits.bind)?;
        let row_block = storage(
            device,
            "row_block",
            bytemuck::cast_slice(&row_block),
            BOUND_ONLY,
            limits.bind,
        )?;
        let PackedU {
            chunks,
            slots,
            covered,
        } = pack_u(model, limits.chunk_floats, limits.bind)?;
        let slots = storage(
            device,
            "slots",
            bytemuck::cast_slice(&slots),
            BOUND_ONLY,
            limits.bind,
        )?;
        Ok(Self {
            w,
            row_block,
            u: chunks,
            slots,
            covered,
        })
    }
}

/// Uploads each non-empty packed chunk's tile table and floats into two storage buffers (each
/// checked against the binding limit) and binds them with `make_bind(tiles, data)`.
fn upload_chunks(
    device: &wgpu::Device,
    name: &str,
    packed: Vec<layout::Packed>,
    limit: u64,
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
            BOUND_ONLY,
            limit,
        )?;
        let data = storage(
            device,
            &format!("{name} chunk {i}"),
            bytemuck::cast_slice(&c.data),
            BOUND_ONLY,
            limit,
        )?;
        chunks.push(Chunk {
            tiles: c.tiles.len() as u32,
            bind: make_bind(&tiles, &data),
            _buffers: [tiles, data],
        });
    }
    Ok(chunks)
}

/// Uploads pass 2's `W` chunks, each bound with the frame, block table, coefficients, row
/// table and `L_g` (through the uniform slot 7 or the storage slot 4).
pub(super) fn upload_w_chunks(
    device: &wgpu::Device,
    pipelines: &Pipelines,
    (frame, blocks, light): (&wgpu::Buffer, &BlockTable, &LightBuffers),
    (w, row_block): (Vec<layout::Packed>, &wgpu::Buffer),
    lg_uniform: bool,
    limit: u64,
) -> Result<Vec<Chunk>, RenderError> {
    upload_chunks(device, "w", w, limit, |tiles, data| {
        let common: [(u32, &wgpu::Buffer); 6] = [
            (0, frame),
            (1, &blocks.table),
            (2, tiles),
            (3, data),
            (5, &blocks.coeffs),
            (6, row_block),
        ];
        let lg_entry = if lg_uniform {
            (7, light.lg.as_entire_binding())
        } else {
            (4, light.lg.as_entire_binding())
        };
        bind_with(
            device,
            "block_coeffs",
            &pipelines.coeffs,
            &common,
            vec![lg_entry],
        )
    })
}

/// Uploads pass 3's `U` chunks, each bound with the frame, block table, coefficients, slot
/// table and the image buffers.
pub(super) fn upload_u_chunks(
    device: &wgpu::Device,
    pipelines: &Pipelines,
    (frame, blocks, [out, display]): (&wgpu::Buffer, &BlockTable, [&wgpu::Buffer; 2]),
    (u, slots): (Vec<layout::Packed>, &wgpu::Buffer),
    limit: u64,
) -> Result<Vec<Chunk>, RenderError> {
    upload_chunks(device, "u", u, limit, |tiles, data| {
        bind(
            device,
            "surface",
            &pipelines.surface,
            &[
                (0, frame),
                (1, &blocks.table),
                (2, tiles),
                (3, data),
                (4, &blocks.coeffs),
                (5, slots),
                (6, out),
                (9, display),
            ],
        )
    })
}
