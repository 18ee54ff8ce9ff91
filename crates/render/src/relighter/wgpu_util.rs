//! Small wgpu helpers of the relighter: buffers that check the binding limit, bind groups
//! from automatic layouts, 2-D dispatch, error scopes, waits and mapped reads.

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use super::GPU_TIMEOUT;
use crate::error::RenderError;

pub(super) fn too_large(what: impl Into<String>, bytes: u64, limit: u64) -> RenderError {
    RenderError::TooLarge {
        what: what.into(),
        bytes,
        limit,
    }
}

/// A storage buffer holding `bytes` (at least 16 bytes, so empty tables still bind).
pub(super) fn storage(
    device: &wgpu::Device,
    label: &str,
    bytes: &[u8],
    extra: wgpu::BufferUsages,
    limit: u64,
) -> Result<wgpu::Buffer, RenderError> {
    if bytes.len() as u64 > limit {
        return Err(too_large(label, bytes.len() as u64, limit));
    }
    let usage = wgpu::BufferUsages::STORAGE | extra;
    if bytes.len() < 16 {
        let mut padded = [0u8; 16];
        padded[..bytes.len()].copy_from_slice(bytes);
        return Ok(
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: &padded,
                usage,
            }),
        );
    }
    Ok(
        device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytes,
            usage,
        }),
    )
}

pub(super) fn zeroed(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    usage: wgpu::BufferUsages,
    limit: u64,
) -> Result<wgpu::Buffer, RenderError> {
    if size > limit {
        return Err(too_large(label, size, limit));
    }
    Ok(device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16).next_multiple_of(4),
        usage,
        mapped_at_creation: false,
    }))
}

pub(super) fn bind(
    device: &wgpu::Device,
    label: &str,
    pipeline: &wgpu::ComputePipeline,
    entries: &[(u32, &wgpu::Buffer)],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|(binding, buf)| wgpu::BindGroupEntry {
            binding: *binding,
            resource: buf.as_entire_binding(),
        })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}

/// Dispatches `groups` workgroups as a 2-D grid within the per-dimension limit; the shaders
/// flatten `(x, y)` and bound-check.
pub(super) fn dispatch(pass: &mut wgpu::ComputePass<'_>, groups: u32, max: u32) {
    if groups == 0 {
        return;
    }
    let x = groups.min(max);
    pass.dispatch_workgroups(x, groups.div_ceil(x), 1);
}

/// Runs `f` inside validation and out-of-memory error scopes and turns a captured error into
/// [`RenderError::Gpu`].
pub(super) fn scoped<T>(
    device: &wgpu::Device,
    during: &'static str,
    f: impl FnOnce() -> Result<T, RenderError>,
) -> Result<T, RenderError> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let out = f();
    let v = pollster::block_on(val.pop());
    let o = pollster::block_on(oom.pop());
    if let Some(e) = v.or(o) {
        return Err(RenderError::Gpu {
            during,
            reason: e.to_string(),
        });
    }
    out
}

pub(super) fn wait(device: &wgpu::Device, index: wgpu::SubmissionIndex) -> Result<(), RenderError> {
    device
        .poll(wgpu::PollType::Wait {
            submission_index: Some(index),
            timeout: Some(GPU_TIMEOUT),
        })
        .map(|_| ())
        .map_err(|e| RenderError::DeviceLost(e.to_string()))
}

/// Maps `buf` for reading after the work already submitted, and hands its bytes to `f`.
pub(super) fn read_mapped<T>(
    device: &wgpu::Device,
    buf: &wgpu::Buffer,
    f: impl FnOnce(&[u8]) -> T,
) -> Result<T, RenderError> {
    let (tx, rx) = mpsc::channel();
    buf.slice(..).map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(GPU_TIMEOUT),
        })
        .map_err(|e| RenderError::DeviceLost(e.to_string()))?;
    match rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(RenderError::DeviceLost(format!("buffer map failed: {e}"))),
        Err(_) => return Err(RenderError::DeviceLost("buffer map never completed".into())),
    }
    let out = {
        let view = buf
            .slice(..)
            .get_mapped_range()
            .map_err(|e| RenderError::DeviceLost(format!("mapped range: {e}")))?;
        f(&view)
    };
    buf.unmap();
    Ok(out)
}

pub(super) fn pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
) -> wgpu::ComputePipeline {
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: None,
        module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    })
}

pub(super) fn module(device: &wgpu::Device, label: &str, src: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(src.into()),
    })
}
