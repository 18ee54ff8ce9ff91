//! Small wgpu helpers of the relighter: buffers that check the binding limit, bind groups
//! from automatic layouts, 2-D dispatch, error scopes, waits and mapped reads.

use std::sync::mpsc;

use super::GPU_TIMEOUT;
use crate::error::RenderError;

/// The size limits every upload is checked against.
#[derive(Clone, Copy)]
pub(super) struct Limits {
    /// Bytes of one storage binding (and of one buffer).
    pub(super) bind: u64,
    /// Floats of one `W` or `U` chunk: float offsets inside a chunk are u32.
    pub(super) chunk_floats: usize,
}

impl Limits {
    /// The limits of `device`.
    pub(super) fn of(device: &wgpu::Device) -> Self {
        let limits = device.limits();
        let bind = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        Self {
            bind,
            chunk_floats: (bind / 4).min(u32::MAX as u64) as usize,
        }
    }
}

pub(super) fn too_large(what: impl Into<String>, bytes: u64, limit: u64) -> RenderError {
    RenderError::TooLarge {
        what: what.into(),
        bytes,
        limit,
    }
}

/// A storage buffer holding `bytes` (at least 16 bytes, so empty tables still bind).
///
/// Unlike `wgpu::util::DeviceExt::create_buffer_init`, which panics when the new buffer
/// cannot be mapped (its creation failed: out of memory, lost device), a failed mapping is an
/// error; inside [`scoped`], wgpu's own error for the creation replaces it.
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
    let size = (bytes.len() as u64)
        .max(16)
        .next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
    let buf = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: wgpu::BufferUsages::STORAGE | extra,
        mapped_at_creation: true,
    });
    {
        let mut view = buf
            .slice(..)
            .get_mapped_range_mut()
            .map_err(|e| RenderError::Gpu {
                during: "filling a new buffer",
                reason: format!(
                    "{label} could not be created (out of memory, or the device is lost): {e}"
                ),
            })?;
        view.slice(..bytes.len()).copy_from_slice(bytes);
    }
    buf.unmap();
    Ok(buf)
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
    bind_with(device, label, pipeline, entries, Vec::new())
}

/// [`bind`] with further entries given as binding resources (e.g. part of a buffer).
pub(super) fn bind_with(
    device: &wgpu::Device,
    label: &str,
    pipeline: &wgpu::ComputePipeline,
    entries: &[(u32, &wgpu::Buffer)],
    extra: Vec<(u32, wgpu::BindingResource<'_>)>,
) -> wgpu::BindGroup {
    let mut all: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|(binding, buf)| wgpu::BindGroupEntry {
            binding: *binding,
            resource: buf.as_entire_binding(),
        })
        .collect();
    all.extend(
        extra
            .into_iter()
            .map(|(binding, resource)| wgpu::BindGroupEntry { binding, resource }),
    );
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &all,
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

/// wgpu's message with the chain of its sources.
fn describe(e: &wgpu::Error) -> String {
    let mut msg = e.to_string();
    let mut src = std::error::Error::source(e);
    while let Some(s) = src {
        let part = s.to_string();
        if !msg.contains(&part) {
            msg.push_str(": ");
            msg.push_str(&part);
        }
        src = s.source();
    }
    msg
}

/// Runs `f` inside out-of-memory, internal and validation error scopes and turns a captured
/// error into [`RenderError::OutOfMemory`] or [`RenderError::Gpu`], so that no wgpu error
/// raised by `f` reaches the device's uncaptured-error handler (which panics by default).
pub(super) fn scoped<T>(
    device: &wgpu::Device,
    during: &'static str,
    f: impl FnOnce() -> Result<T, RenderError>,
) -> Result<T, RenderError> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let internal = device.push_error_scope(wgpu::ErrorFilter::Internal);
    let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let out = f();
    let v = pollster::block_on(val.pop());
    let i = pollster::block_on(internal.pop());
    let o = pollster::block_on(oom.pop());
    if let Some(e) = o {
        return Err(RenderError::OutOfMemory {
            during,
            reason: describe(&e),
        });
    }
    if let Some(e) = v.or(i) {
        return Err(RenderError::Gpu {
            during,
            reason: describe(&e),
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
    pipeline_with(device, module, entry, &[])
}

/// [`pipeline`] with values for pipeline-overridable constants.
pub(super) fn pipeline_with(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: None,
        module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            ..Default::default()
        },
        cache: None,
    })
}

pub(super) fn module(device: &wgpu::Device, label: &str, src: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(src.into()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wgpu_errors_inside_a_scope_are_errors_not_panics() {
        if crate::gpu_tests_disabled() {
            return;
        }
        let gpu = crate::Gpu::new_headless().expect("a GPU adapter (lavapipe)");
        let dev = &gpu.device;
        // A buffer larger than the device allows, asked of wgpu directly (the relighter's own
        // checks refuse it before): wgpu's validation error comes back as an error.
        let too_big = dev.limits().max_buffer_size + 1024;
        let err = scoped(dev, "a test", || {
            let _b = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("huge"),
                size: too_big,
                usage: wgpu::BufferUsages::STORAGE,
                mapped_at_creation: false,
            });
            Ok(())
        })
        .unwrap_err();
        assert!(
            matches!(&err, RenderError::Gpu { during: "a test", reason } if reason.contains("huge")),
            "{err}"
        );
        // A buffer wgpu refuses inside `storage` (MAP_READ cannot go with STORAGE): the failed
        // mapping is an error, replaced by wgpu's reason, where `create_buffer_init` panics.
        let err = scoped(dev, "a test", || {
            storage(
                dev,
                "refused",
                &[1u8; 64],
                wgpu::BufferUsages::MAP_READ,
                u64::MAX,
            )
        })
        .unwrap_err();
        assert!(
            matches!(&err, RenderError::Gpu { during: "a test", reason } if reason.contains("refused")),
            "{err}"
        );
        // Our own limit check names the buffer and both sizes.
        let err = storage(dev, "table", &[0u8; 100], wgpu::BufferUsages::empty(), 64).unwrap_err();
        assert!(
            matches!(&err, RenderError::TooLarge { what, bytes: 100, limit: 64 } if what == "table"),
            "{err}"
        );
        // The device still works afterwards.
        let ok = scoped(dev, "a test", || {
            storage(
                dev,
                "fine",
                &[7u8; 64],
                wgpu::BufferUsages::empty(),
                u64::MAX,
            )
        });
        assert!(ok.is_ok(), "{:?}", ok.err());
    }
}
