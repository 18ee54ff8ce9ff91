//! Headless device setup, apart from the passes (which take `&Device, &Queue`).

use crate::error::RenderError;

/// `RELIGHT_NO_GPU=1` (or any value but `0` / empty) says there is no GPU: GPU tests skip.
/// Otherwise a missing adapter is a failure.
pub fn gpu_tests_disabled() -> bool {
    std::env::var("RELIGHT_NO_GPU").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// Which adapters to try first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterPreference {
    /// Software adapters (`DeviceType::Cpu`, e.g. lavapipe) first: reproducible tests.
    Software,
    /// Discrete, then integrated GPUs first: speed.
    HighPerformance,
}

/// A device and queue with the adapter they came from.
pub struct Gpu {
    /// The logical device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// Name, backend and type of the adapter.
    pub adapter_info: wgpu::AdapterInfo,
}

/// What the relighter needs of an adapter beyond WebGPU's baseline: compute shaders, and texture
/// view formats (the display texture is written as `Rgba8Unorm` storage and sampled through an
/// `Rgba8UnormSrgb` view). OpenGL adapters such as Mesa's llvmpipe GL lack the second: they are
/// passed over for one that has both (lavapipe on Vulkan), and when there is none the error names
/// them and what they lack, rather than failing later inside the relighter's setup.
pub const REQUIRED_DOWNLEVEL: wgpu::DownlevelFlags =
    wgpu::DownlevelFlags::COMPUTE_SHADERS.union(wgpu::DownlevelFlags::VIEW_FORMATS);

/// Why the adapters in `unsuitable` (name, backend, the required flags they lack) were passed
/// over, for [`RenderError::NoAdapter`].
fn unsuitable_note(unsuitable: &[(String, wgpu::Backend, wgpu::DownlevelFlags)]) -> String {
    if unsuitable.is_empty() {
        return String::new();
    }
    let list: Vec<String> = unsuitable
        .iter()
        .map(|(name, backend, missing)| {
            let flags: Vec<&str> = missing.iter_names().map(|(flag, _)| flag).collect();
            format!("{name} ({backend:?}) lacks {}", flags.join(" | "))
        })
        .collect();
    format!(
        "; passed over: {} (on Linux, Mesa's lavapipe on Vulkan has everything: install \
         mesa-vulkan-drivers)",
        list.join(", ")
    )
}

fn type_rank(t: wgpu::DeviceType, pref: AdapterPreference) -> u32 {
    use wgpu::DeviceType as D;
    match pref {
        AdapterPreference::Software => match t {
            D::Cpu => 0,
            D::IntegratedGpu => 1,
            D::DiscreteGpu => 2,
            D::VirtualGpu => 3,
            D::Other => 4,
        },
        AdapterPreference::HighPerformance => match t {
            D::DiscreteGpu => 0,
            D::IntegratedGpu => 1,
            D::VirtualGpu => 2,
            D::Cpu => 3,
            D::Other => 4,
        },
    }
}

fn backend_rank(b: wgpu::Backend) -> u32 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    }
}

/// The adapter relight runs on, of `adapters` (enumerated for `backends`, which only the error
/// names): adapters without [`REQUIRED_DOWNLEVEL`], not named by `WGPU_ADAPTER_NAME` (where set;
/// a case-insensitive substring) or failing `usable` (the desktop app's check that an adapter can
/// present to its window) are passed over; of the rest, the first by device type in `pref`'s
/// order, Vulkan, Metal and DX12 before OpenGL. Shared by headless devices ([`Gpu::new`]) and
/// the desktop app, so both choose alike. No adapter left is [`RenderError::NoAdapter`], naming
/// the ones passed over for missing capabilities.
pub fn pick_adapter(
    adapters: &[wgpu::Adapter],
    pref: AdapterPreference,
    backends: wgpu::Backends,
    usable: impl Fn(&wgpu::Adapter) -> bool,
) -> Result<wgpu::Adapter, RenderError> {
    let wanted = std::env::var("WGPU_ADAPTER_NAME")
        .ok()
        .filter(|s| !s.is_empty())
        .map(|s| s.to_lowercase());
    let mut unsuitable = Vec::new();
    let mut candidates: Vec<&wgpu::Adapter> = adapters
        .iter()
        .filter(|a| {
            wanted
                .as_ref()
                .is_none_or(|w| a.get_info().name.to_lowercase().contains(w.as_str()))
        })
        .filter(|a| {
            let missing = REQUIRED_DOWNLEVEL - a.get_downlevel_capabilities().flags;
            if !missing.is_empty() {
                let i = a.get_info();
                unsuitable.push((i.name, i.backend, missing));
            }
            missing.is_empty()
        })
        .filter(|a| usable(a))
        .collect();
    candidates.sort_by_key(|a| {
        let i = a.get_info();
        (type_rank(i.device_type, pref), backend_rank(i.backend))
    });
    match candidates.first() {
        Some(a) => Ok((*a).clone()),
        None => {
            let why = match wanted {
                Some(w) => format!(" whose name contains '{w}' (WGPU_ADAPTER_NAME)"),
                None => format!(
                    " for backends {backends:?} (set WGPU_BACKEND, or RELIGHT_NO_GPU=1 to skip GPU tests)"
                ),
            } + &unsuitable_note(&unsuitable);
            Err(RenderError::NoAdapter(why))
        }
    }
}

impl Gpu {
    /// A device on a software adapter first (see [`Gpu::new`]).
    pub fn new_headless() -> Result<Gpu, RenderError> {
        Self::new(AdapterPreference::Software)
    }

    /// A headless device. Backends follow `WGPU_BACKEND`; `WGPU_ADAPTER_NAME` keeps only
    /// adapters whose name contains it (case-insensitive). The device gets the adapter's real
    /// limits and, where offered, `TIMESTAMP_QUERY` and `SHADER_FLOAT32_ATOMIC` (pass 1 then
    /// adds with float atomics rather than compare-exchange loops). Adapters without
    /// [`REQUIRED_DOWNLEVEL`] are passed over; no adapter left is an error that names them.
    pub fn new(pref: AdapterPreference) -> Result<Gpu, RenderError> {
        Self::with_limits(pref, wgpu::Features::all(), |_| {})
    }

    /// A software-first device without optional features (no timestamps, no float atomics):
    /// the paths a device shared with another renderer that asked for none of them takes.
    pub fn new_without_features() -> Result<Gpu, RenderError> {
        Self::with_limits(AdapterPreference::Software, wgpu::Features::empty(), |_| {})
    }

    /// A software-first device whose storage bindings are capped at `max_binding` bytes, to
    /// exercise the splitting of models across bindings on any adapter.
    pub fn new_limited(max_binding: u64) -> Result<Gpu, RenderError> {
        Self::new_with_limits(AdapterPreference::Software, |l| {
            l.max_storage_buffer_binding_size = l.max_storage_buffer_binding_size.min(max_binding);
        })
    }

    /// A headless device (as [`Gpu::new`]) whose limits are the adapter's, changed by
    /// `adjust` (for instance a lower `max_buffer_size`, to exercise the size checks).
    /// Limits above the adapter's make device creation fail with
    /// [`RenderError::RequestDevice`].
    pub fn new_with_limits(
        pref: AdapterPreference,
        adjust: impl FnOnce(&mut wgpu::Limits),
    ) -> Result<Gpu, RenderError> {
        Self::with_limits(pref, wgpu::Features::all(), adjust)
    }

    /// `optional` masks the optional features asked for.
    fn with_limits(
        pref: AdapterPreference,
        optional: wgpu::Features,
        adjust: impl FnOnce(&mut wgpu::Limits),
    ) -> Result<Gpu, RenderError> {
        let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let adapter = pick_adapter(&adapters, pref, backends, |_| true)?;
        let adapter_info = adapter.get_info();
        let features = adapter.features()
            & optional
            & (wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::SHADER_FLOAT32_ATOMIC);
        let mut limits = adapter.limits();
        adjust(&mut limits);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("relight"),
            required_features: features,
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| RenderError::RequestDevice {
            adapter: adapter_info.name.clone(),
            reason: e.to_string(),
        })?;
        Ok(Gpu {
            device,
            queue,
            adapter_info,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passed_over_adapters_are_named_with_what_they_lack() {
        assert_eq!(unsuitable_note(&[]), "");
        let note = unsuitable_note(&[(
            "llvmpipe (LLVM 15.0.6, 256 bits)".into(),
            wgpu::Backend::Gl,
            wgpu::DownlevelFlags::VIEW_FORMATS,
        )]);
        assert!(
            note.contains("llvmpipe (LLVM 15.0.6, 256 bits) (Gl) lacks VIEW_FORMATS ("),
            "{note}"
        );
        assert!(note.contains("mesa-vulkan-drivers"), "{note}");
        let err = RenderError::NoAdapter(format!(" for backends all{note}")).to_string();
        assert!(
            err.starts_with("no GPU adapter found for backends all; passed over: llvmpipe"),
            "{err}"
        );
    }

    #[test]
    fn a_compliant_adapter_has_every_required_downlevel_flag() {
        // What a fully compliant adapter (lavapipe, any Vulkan, Metal or DX12 GPU) reports.
        let compliant = wgpu::DownlevelCapabilities::default().flags;
        assert!((REQUIRED_DOWNLEVEL - compliant).is_empty());
    }
}
