//! A model built by the real compressor (`compress::compress` on a dense transport matrix with
//! smooth shading and a hard shadow): the GPU matches the CPU twin, and the compressed render
//! stays within what the tolerance promises of the uncompressed product `T·L`.

mod common;

use compress::{CompressSettings, DenseSource, Method, compress};
use cubemap::Cubemap;
use glam::DVec3;
use render::env::sky_environment_with_res;
use render::{FrameParams, Relighter, SkyParams, cpu};

const W: usize = 32;
const H: usize = 32;
const R: usize = 8;

/// Lambertian transport of a bumpy surface, shadowed on the left half by a wall that hides
/// the lights with x < 0, and a corner that sees the environment.
fn dense() -> (DenseSource, Vec<[f32; 3]>) {
    let cube = Cubemap::new(R);
    let l = cube.lights();
    let mut t = vec![0.0f32; W * H * l];
    let mut mask = vec![true; W * H];
    let mut normals = vec![[0.0f32; 3]; W * H];
    for y in 0..H {
        for x in 0..W {
            let px = y * W + x;
            let (u, v) = (x as f64 / W as f64 - 0.5, y as f64 / H as f64 - 0.5);
            if u > 0.35 && v < -0.35 {
                mask[px] = false;
                let d = DVec3::new(u, -v, -1.0).normalize();
                normals[px] = [d.x as f32, d.y as f32, d.z as f32];
                continue;
            }
            let n = DVec3::new((6.0 * u).sin() * 0.4, 1.0, (5.0 * v).cos() * 0.4).normalize();
            for j in 0..l {
                let w = cube.direction(j);
                let shadowed = u < 0.0 && w.x < 0.0;
                if !shadowed {
                    t[px * l + j] =
                        (n.dot(w).max(0.0) * cube.solid_angle(j) / std::f64::consts::PI) as f32;
                }
            }
        }
    }
    let src = DenseSource {
        width: W,
        height: H,
        lights: l,
        t,
        mask,
    };
    (src, normals)
}

#[test]
fn compressed_model_renders_within_its_tolerance() {
    let (src, normals) = dense();
    let tol = 0.05;
    let settings = CompressSettings {
        tolerance: tol,
        method: Method::Adaptive,
        tile: 32,
        ..Default::default()
    };
    let (mut model, report) = compress(&src, &settings, &|_| {}).expect("compress");
    model.albedo = (0..W * H)
        .map(|i| [0.9, 0.6 + 0.3 * (i % 7) as f32 / 7.0, 0.5])
        .collect();
    model.normal = normals;
    assert_eq!(model.cube as usize, R);
    eprintln!(
        "N {} blocks {} c/p {:.1} rel error {:.4}",
        model.n_global,
        model.blocks.len(),
        report.cost_per_pixel,
        model.error.rel_error
    );
    let env = sky_environment_with_res(&SkyParams::default(), 32);
    let params = FrameParams {
        yaw_deg: 50.0,
        pitch_deg: 5.0,
        ..Default::default()
    };
    let twin = cpu::render(&model, &env, &params).unwrap();

    // Uncompressed product a ⊙ T L (surface pixels) with the same projected light.
    let cube = Cubemap::new(R);
    let light = env.project(&cube, params.rotation());
    let l = cube.lights();
    let mut norm_t = 0.0f64;
    let mut err2 = [0.0f64; 3];
    let mut ref2 = [0.0f64; 3];
    for px in 0..W * H {
        if !src.mask[px] {
            continue;
        }
        let row = &src.t[px * l..(px + 1) * l];
        norm_t += row.iter().map(|&v| (v as f64).powi(2)).sum::<f64>();
        for c in 0..3 {
            let b: f64 = row
                .iter()
                .zip(&light)
                .map(|(&t, lj)| t as f64 * lj[c])
                .sum();
            let b = b * model.albedo[px][c] as f64;
            err2[c] += (twin[px][c] - b).powi(2);
            ref2[c] += b * b;
        }
    }
    for c in 0..3 {
        // ‖a ⊙ (T − T̃) L‖ ≤ ‖T − T̃‖_F ‖L‖ ≤ ε_achieved ‖T‖_F ‖L‖ (albedo ≤ 1).
        let norm_l = light.iter().map(|v| v[c] * v[c]).sum::<f64>().sqrt();
        let bound = model.error.rel_error * norm_t.sqrt() * norm_l;
        let err = err2[c].sqrt();
        eprintln!(
            "channel {c}: image error {:.4} of ‖B‖, bound {:.4}",
            err / ref2[c].sqrt(),
            bound / ref2[c].sqrt()
        );
        assert!(model.error.rel_error <= tol * (1.0 + 1e-6));
        assert!(err <= bound * (1.0 + 1e-6), "channel {c}: {err} > {bound}");
        // The bound is loose for a smooth sky; in practice the image error is of the order of
        // the tolerance (a check that fails if the compressed blocks were wrong).
        assert!(
            err <= 2.0 * tol * ref2[c].sqrt(),
            "channel {c}: image error {err}"
        );
    }

    let Some(gpu) = common::gpu() else { return };
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    r.render(&gpu.device, &gpu.queue, &params).unwrap();
    let img = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    let (err, peak) = common::max_err(&img.rgb, &twin);
    assert!(peak > 1e-3);
    assert!(err <= 1e-4 * peak, "GPU vs CPU: {err} of {peak}");
}
