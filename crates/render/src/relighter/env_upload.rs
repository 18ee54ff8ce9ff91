//! An environment on the GPU: its energies (pass 1's splat) and radiances (the background
//! pixels) and their bind groups, made at build time and on every `set_environment`.

use super::model_buffers::BOUND_ONLY;
use super::wgpu_util::{bind, storage};
use super::{EnvBuffers, Pipelines};
use crate::env::Environment;
use crate::error::RenderError;

/// The buffers an environment's bind groups use besides its own: pass 1's splat target and
/// seam table, and the background pixels with the image buffers pass 3 writes.
pub(super) struct EnvTargets<'a> {
    pub(super) frame: &'a wgpu::Buffer,
    pub(super) l_energy: &'a wgpu::Buffer,
    pub(super) seam: &'a wgpu::Buffer,
    pub(super) out: &'a wgpu::Buffer,
    pub(super) display: &'a wgpu::Buffer,
    pub(super) env_pixels: &'a wgpu::Buffer,
    pub(super) n_env_pixels: u32,
}

/// Uploads an environment's energies (pass 1's splat) and radiances (the background) and
/// binds them; no background bind group when no pixel sees the environment.
pub(super) fn env_buffers(
    device: &wgpu::Device,
    pipelines: &Pipelines,
    t: &EnvTargets<'_>,
    env: &Environment,
    limit: u64,
) -> Result<EnvBuffers, RenderError> {
    let cube = env.cube();
    let vec4 = |v: &[[f64; 3]]| -> Vec<[f32; 4]> {
        v.iter()
            .map(|x| [x[0] as f32, x[1] as f32, x[2] as f32, 0.0])
            .collect()
    };
    let energy_buf = storage(
        device,
        "env energy",
        bytemuck::cast_slice(&vec4(env.energies())),
        BOUND_ONLY,
        limit,
    )?;
    let rad_buf = storage(
        device,
        "env radiance",
        bytemuck::cast_slice(&vec4(env.radiances())),
        BOUND_ONLY,
        limit,
    )?;
    let splat_bind = bind(
        device,
        "splat",
        &pipelines.splat,
        &[(0, t.frame), (2, &energy_buf), (3, t.l_energy), (8, t.seam)],
    );
    let background_bind = (t.n_env_pixels > 0).then(|| {
        bind(
            device,
            "background",
            &pipelines.background,
            &[
                (0, t.frame),
                (6, t.out),
                (7, t.env_pixels),
                (8, &rad_buf),
                (9, t.display),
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
