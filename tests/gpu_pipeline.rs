//! bake → compress → render on lavapipe (or any adapter): the GPU against its f64 CPU twin, and
//! the compressed image against the uncompressed product T·L.
//!
//! These tests fail when no adapter is found, unless `RELIGHT_NO_GPU=1` says there is no GPU.

use relight_tests::{assets_dir, model_of};

fn params(yaw: f32) -> render::FrameParams {
    render::FrameParams {
        yaw_deg: yaw,
        pitch_deg: 10.0,
        roll_deg: 0.0,
        exposure_ev: 0.0,
        tonemap: render::Tonemap::None,
        accuracy: None,
    }
}

/// Largest |GPU − CPU| over the image, relative to the image's peak.
fn gpu_vs_cpu(
    model: &compress::Model,
    env: &render::Environment,
    p: &render::FrameParams,
) -> anyhow::Result<f64> {
    let gpu = render::Gpu::new_headless()?;
    let mut r = render::Relighter::new(&gpu.device, &gpu.queue, model, env)?;
    r.render(&gpu.device, &gpu.queue, p)?;
    let img = r.read_linear(&gpu.device, &gpu.queue)?;
    let cpu = render::cpu::render(model, env, p)?;
    assert_eq!(img.rgb.len(), cpu.len());
    let peak = cpu.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(peak > 0.0, "the CPU twin rendered a black image");
    let err = img
        .rgb
        .iter()
        .zip(&cpu)
        .flat_map(|(g, c)| (0..3).map(move |k| (g[k] as f64 - c[k]).abs()))
        .fold(0.0f64, f64::max);
    Ok(err / peak)
}

#[test]
fn gpu_matches_cpu_twin_on_the_default_scene_under_the_sky() -> anyhow::Result<()> {
    if render::gpu_tests_disabled() {
        return Ok(());
    }
    let (model, _) = model_of(&bake::default_scene(), 48, 8)?;
    let env = render::sky_environment(&render::SkyParams::default());
    let e = gpu_vs_cpu(&model, &env, &params(30.0))?;
    assert!(e <= 1e-4, "max |GPU − CPU| = {e:e} of the peak");
    Ok(())
}

#[test]
fn gpu_matches_cpu_twin_on_a_real_scene_with_a_real_env_map() -> anyhow::Result<()> {
    if render::gpu_tests_disabled() {
        return Ok(());
    }
    let scene = bake::load_scene(&assets_dir().join("scenes/TransmissionTest.glb"))?;
    let (model, _) = model_of(&scene, 48, 8)?;
    let env = render::load_environment(&assets_dir().join("envmaps/spiaggia_di_mondello_1k.hdr"))?;
    let e = gpu_vs_cpu(&model, &env, &params(-75.0))?;
    assert!(e <= 1e-4, "max |GPU − CPU| = {e:e} of the peak");
    Ok(())
}

/// ‖a ⊙ (T − T̃) L‖ ≤ max|a| · ‖T − T̃‖₂ · ‖L‖ ≤ max|a| · ε ‖T‖_F ‖L‖ per colour channel: the
/// tolerance bounds the image error for every lighting.
#[test]
fn compressed_render_is_within_the_tolerance_of_t_times_l() -> anyhow::Result<()> {
    let (model, dense) = model_of(&bake::default_scene(), 40, 8)?;
    let cube = bake::Cubemap::new(model.cube as usize);
    let l = cube.lights();
    let norm_t = dense
        .t
        .iter()
        .enumerate()
        .filter(|(i, _)| dense.mask[i / l])
        .map(|(_, v)| (*v as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    for env_name in ["studio_small_03_1k.hdr", "potsdamer_platz_1k.hdr"] {
        let env = render::load_environment(&assets_dir().join("envmaps").join(env_name))?;
        let p = params(45.0);
        let light = env.project(&cube, p.rotation());
        let img = render::cpu::render(&model, &env, &p)?;
        for c in 0..3 {
            let (mut num, mut den, mut a_max) = (0.0f64, 0.0f64, 0.0f64);
            for (x, row) in dense.t.chunks_exact(l).enumerate() {
                if !dense.mask[x] {
                    continue;
                }
                let a = model.albedo[x][c] as f64;
                a_max = a_max.max(a.abs());
                let exact: f64 = a * row
                    .iter()
                    .zip(&light)
                    .map(|(t, lj)| *t as f64 * lj[c])
                    .sum::<f64>();
                num += (img[x][c] - exact).powi(2);
                den += exact * exact;
            }
            let norm_l = light.iter().map(|v| v[c] * v[c]).sum::<f64>().sqrt();
            let bound = a_max * model.tolerance * norm_t * norm_l;
            eprintln!(
                "{env_name} channel {c}: ‖B̃ − B‖ = {:.4e} (relative {:.4}), bound {bound:.4e}",
                num.sqrt(),
                (num / den).sqrt()
            );
            assert!(
                num.sqrt() <= bound,
                "{env_name} channel {c}: error above the tolerance bound"
            );
            assert!(
                (num / den).sqrt() < 2.0 * model.tolerance,
                "{env_name}: relative image error above 2ε"
            );
        }
    }
    Ok(())
}
