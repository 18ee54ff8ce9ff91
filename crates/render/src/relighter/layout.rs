//! GPU-side layouts (`#[repr(C)]`, checked sizes) mirrored by the WGSL structs, and the
//! host-side staging of tiles for one storage binding.

use bytemuck::{Pod, Zeroable};
use compress::Model;

use super::wgpu_util::too_large;
use super::{U_TILE, W_TILE};
use crate::error::RenderError;

/// The frame uniform; mirrors `Frame` in `shaders/cube.wgsl` field by field (96 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct FrameUniform {
    /// Columns of the environment rotation (xyz, w unused).
    pub(super) rot: [[f32; 4]; 3],
    /// Bake cubemap resolution R.
    pub(super) cube_r: u32,
    /// Env cube resolution.
    pub(super) env_r: u32,
    /// Env texel count.
    pub(super) env_texels: u32,
    /// Global basis count N.
    pub(super) n_global: u32,
    /// Light count l.
    pub(super) lights: u32,
    /// Image width.
    pub(super) width: u32,
    /// Image height.
    pub(super) height: u32,
    /// Exposure factor `2^EV`.
    pub(super) exposure: f32,
    /// Tone map code ([`crate::Tonemap::code`]).
    pub(super) tonemap: u32,
    /// Row pitch of the display buffer in pixels ([`super::display_pitch`]).
    pub(super) display_pitch: u32,
    /// Padding to 16 bytes.
    pub(super) pad: [u32; 2],
}
const _: () = assert!(std::mem::size_of::<FrameUniform>() == 96);

/// One block; mirrors `BlockInfo` in `blocks.wgsl` and `pixels.wgsl` (16 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct GpuBlock {
    /// Local basis count `n_i`.
    pub(super) n: u32,
    /// Bases used this frame, `k_i ≤ n_i`.
    pub(super) keep: u32,
    /// First entry of the block's coefficients in the coefficient buffer.
    pub(super) c_offset: u32,
    /// Pixel count `p_i`.
    pub(super) p: u32,
}
const _: () = assert!(std::mem::size_of::<GpuBlock>() == 16);

/// A tile: `WTile` in `blocks.wgsl` (unused, first global row, rows, offset of its
/// `N × count` floats) or `Tile` in `pixels.wgsl` (block, first slot, pixels, offset of its
/// `n × len` floats).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct GpuTile {
    /// Block index.
    pub(super) block: u32,
    /// First row (W) or first pixel slot (U).
    pub(super) first: u32,
    /// Rows (W) or pixels (U) in the tile.
    pub(super) count: u32,
    /// Offset of the tile's floats in its chunk.
    pub(super) offset: u32,
}
const _: () = assert!(std::mem::size_of::<GpuTile>() == 16);

/// A surface pixel's albedo and index; mirrors `Slot` (16 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct GpuSlot {
    /// Linear RGB albedo.
    pub(super) albedo: [f32; 3],
    /// Pixel index `i · width + j`.
    pub(super) pixel: u32,
}
const _: () = assert!(std::mem::size_of::<GpuSlot>() == 16);

/// A background pixel's view direction and index; mirrors `EnvPixel` (16 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct GpuEnvPixel {
    /// World-space view direction.
    pub(super) dir: [f32; 3],
    /// Pixel index.
    pub(super) pixel: u32,
}
const _: () = assert!(std::mem::size_of::<GpuEnvPixel>() == 16);

/// Tiles and floats destined for one storage binding.
#[derive(Default)]
pub(super) struct Packed {
    pub(super) tiles: Vec<GpuTile>,
    pub(super) data: Vec<f32>,
}

/// Packs the rows of every block's `W_i` (row g is coefficient g) into tiles of [`W_TILE`]
/// consecutive rows in chunks of at most `chunk_floats` floats. A tile is `N × quads` vec4s,
/// m-major, where a quad is 4 consecutive rows (the last one padded with zeros); its offset
/// counts vec4s. Returns the chunks and the block of each row, padded with the last block to a
/// multiple of 4 rows.
pub(super) fn pack_w(
    model: &Model,
    chunk_floats: usize,
    bind_limit: u64,
) -> Result<(Vec<Packed>, Vec<u32>), RenderError> {
    let n_global = model.n_global as usize;
    let c_total: usize = model.blocks.iter().map(|b| b.n as usize).sum();
    // W: every row of every block in one list (row g is coefficient g), cut into tiles of
    // W_TILE consecutive rows (across blocks, so pass-2 workgroups are full), chunked.
    let mut row_block: Vec<u32> = Vec::with_capacity(c_total.next_multiple_of(4));
    let mut row_src: Vec<usize> = Vec::with_capacity(c_total);
    for (bi, b) in model.blocks.iter().enumerate() {
        for k in 0..b.n as usize {
            row_block.push(bi as u32);
            row_src.push(b.w_offset as usize + k * n_global);
        }
    }
    let last = row_block.last().copied().unwrap_or(0);
    row_block.resize(c_total.next_multiple_of(4), last);
    let mut w_packed = vec![Packed::default()];
    for g0 in (0..row_src.len()).step_by(W_TILE) {
        let count = (row_src.len() - g0).min(W_TILE);
        let quads = count.div_ceil(4);
        let need = quads * 4 * n_global;
        if need > chunk_floats {
            return Err(too_large(
                format!("a {count}-row tile of W (N = {n_global})"),
                need as u64 * 4,
                bind_limit,
            ));
        }
        if w_packed
            .last()
            .is_some_and(|c| c.data.len() + need > chunk_floats)
        {
            w_packed.push(Packed::default());
        }
        let c = w_packed.last_mut().expect("one chunk at least");
        c.tiles.push(GpuTile {
            block: 0,
            first: g0 as u32,
            count: count as u32,
            offset: (c.data.len() / 4) as u32,
        });
        for m in 0..n_global {
            for r in 0..quads * 4 {
                c.data.push(if r < count {
                    model.w[row_src[g0 + r] + m]
                } else {
                    0.0
                });
            }
        }
    }
    Ok((w_packed, row_block))
}

/// The packed `U`: chunks, the slot table in tile order, and which pixels a block covers.
pub(super) struct PackedU {
    /// Tiles and floats per storage binding.
    pub(super) chunks: Vec<Packed>,
    /// Albedo and index of each surface pixel, in tile order.
    pub(super) slots: Vec<GpuSlot>,
    /// Per pixel: whether some block writes it.
    pub(super) covered: Vec<bool>,
}

/// Packs every block's `U_i` into tiles of at most [`U_TILE`] pixels, in chunks of at most
/// `chunk_floats` floats. A tile is `n × quads` vec4s, k-major, where a quad is 4 consecutive
/// pixels of the tile (the last one padded with zeros), so that one invocation evaluates 4
/// pixels with one vec4 load per basis; the tile's offset counts vec4s.
pub(super) fn pack_u(
    model: &Model,
    chunk_floats: usize,
    bind_limit: u64,
) -> Result<PackedU, RenderError> {
    let pixels = model.width as usize * model.height as usize;
    // U pixel tiles, chunked, with the slot table in tile order.
    let mut u_packed = vec![Packed::default()];
    let mut slots: Vec<GpuSlot> = Vec::new();
    let mut covered = vec![false; pixels];
    for (bi, b) in model.blocks.iter().enumerate() {
        let (n, p) = (b.n as usize, b.p as usize);
        for q0 in (0..p).step_by(U_TILE) {
            let len = (p - q0).min(U_TILE);
            let quads = len.div_ceil(4);
            let need = n * quads * 4;
            if need > chunk_floats {
                return Err(too_large(
                    format!("a {len}-pixel tile of U (block {bi})"),
                    need as u64 * 4,
                    bind_limit,
                ));
            }
            if u_packed
                .last()
                .is_some_and(|c| c.data.len() + need > chunk_floats)
            {
                u_packed.push(Packed::default());
            }
            let c = u_packed.last_mut().expect("one chunk at least");
            c.tiles.push(GpuTile {
                block: bi as u32,
                first: slots.len() as u32,
                count: len as u32,
                offset: (c.data.len() / 4) as u32,
            });
            let base = b.u_offset as usize;
            for k in 0..n {
                for q in 0..quads * 4 {
                    c.data.push(if q < len {
                        model.u[base + (q0 + q) * n + k]
                    } else {
                        0.0
                    });
                }
            }
            for q in 0..len {
                let px = model.pixels[b.pixel_offset as usize + q0 + q];
                covered[px as usize] = true;
                slots.push(GpuSlot {
                    albedo: model.albedo[px as usize],
                    pixel: px,
                });
            }
        }
    }
    Ok(PackedU {
        chunks: u_packed,
        slots,
        covered,
    })
}
