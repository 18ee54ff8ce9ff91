//! Hard lighting on the GPU against the f64 twin: a sun 10⁵ times brighter than the sky, a
//! single lit texel, an all-black map. The stated error is relative to the peak of the pixels
//! that see the scene (pixels that see the sun directly would make any error look small).

use relight_tests::model_of;

/// A 256 × 128 lat-long map: `sky` everywhere, `sun` on a 2 × 2 pixel patch at (row, column).
fn latlong(sky: f32, sun: f32, row: usize, col: usize) -> render::Environment {
    let (w, h) = (256usize, 128usize);
    let mut rgb = vec![[sky; 3]; w * h];
    for r in row..row + 2 {
        for c in col..col + 2 {
            rgb[r * w + c] = [sun, sun * 0.9, sun * 0.8];
        }
    }
    let img = render::EnvImage {
        width: w as u32,
        height: h as u32,
        rgb,
    };
    render::Environment::from_image(&img, 64, std::path::Path::new("synthetic.hdr"))
        .expect("a valid synthetic lat-long map")
}

/// (max |GPU − CPU| over surface pixels, peak of the CPU surface pixels).
fn surface_error(model: &compress::Model, env: &render::Environment) -> anyhow::Result<(f64, f64)> {
    let p = render::FrameParams {
        yaw_deg: 20.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
        exposure_ev: 0.0,
        tonemap: render::Tonemap::None,
        accuracy: None,
    };
    let gpu = render::Gpu::new_headless()?;
    let mut r = render::Relighter::new(&gpu.device, &gpu.queue, model, env)?;
    r.render(&gpu.device, &gpu.queue, &p)?;
    let img = r.read_linear(&gpu.device, &gpu.queue)?;
    let cpu = render::cpu::render(model, env, &p)?;
    let (mut err, mut peak) = (0.0f64, 0.0f64);
    for (x, (g, c)) in img.rgb.iter().zip(&cpu).enumerate() {
        if model.mask[x] == 0 {
            continue;
        }
        for k in 0..3 {
            assert!(g[k].is_finite(), "pixel {x} is not finite on the GPU");
            err = err.max((g[k] as f64 - c[k]).abs());
            peak = peak.max(c[k].abs());
        }
    }
    Ok((err, peak))
}

#[test]
fn hard_lighting_stays_within_1e_4_of_the_surface_peak() -> anyhow::Result<()> {
    if render::gpu_tests_disabled() {
        return Ok(());
    }
    let (model, _) = model_of(&bake::default_scene(), 40, 8)?;
    // The sun 25° above the horizon (row 128·(90−25)/180 ≈ 46), 10⁵ × the sky's radiance.
    let cases = [
        ("sun 1e5 × sky", latlong(1.0, 1e5, 46, 40)),
        ("single lit texel", latlong(0.0, 50.0, 20, 100)),
    ];
    for (name, env) in &cases {
        let (err, peak) = surface_error(&model, env)?;
        eprintln!(
            "{name}: max |GPU − CPU| = {err:.3e}, surface peak {peak:.3e}, ratio {:.2e}",
            err / peak
        );
        assert!(peak > 0.0, "{name}: the scene is black");
        assert!(
            err <= 1e-4 * peak,
            "{name}: GPU error {err:e} above 1e-4 of the surface peak {peak:e}"
        );
    }
    Ok(())
}

#[test]
fn an_all_black_map_renders_exactly_black() -> anyhow::Result<()> {
    if render::gpu_tests_disabled() {
        return Ok(());
    }
    let (model, _) = model_of(&bake::default_scene(), 32, 8)?;
    let env = latlong(0.0, 0.0, 0, 0);
    let (err, peak) = surface_error(&model, &env)?;
    assert_eq!(peak, 0.0, "the CPU twin lit a black scene");
    assert_eq!(err, 0.0, "the GPU lit a black scene");
    Ok(())
}
