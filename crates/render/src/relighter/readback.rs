//! Reading a frame back to the host: the linear image and the display values.

use super::Relighter;
use super::wgpu_util::{read_mapped, scoped, wait};
use crate::Image;
use crate::error::RenderError;

impl Relighter {
    /// Copies `size` bytes into a new mappable buffer with `encode` and waits for the copy.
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
}
