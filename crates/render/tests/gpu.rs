//! GPU passes against their f64 CPU twins on lavapipe (or any adapter): hand-built models,
//! the procedural sky and real env maps, rotations, truncation, output and bad input.

mod common;

use common::{Spec, max_err, random_model};
use render::env::{Environment, sky_environment_with_res};
use std::time::{Duration, Instant};

use render::gpu::AdapterPreference;
use render::{FrameParams, Gpu, Relighter, RenderError, SkyParams, Tonemap, cpu};

fn spec(seed: u64) -> Spec {
    Spec {
        width: 40,
        height: 28,
        cube: 8,
        n_global: 48,
        block_sizes: vec![(8, 8), (16, 8), (4, 4), (16, 16), (8, 4)],
        max_n: 20,
        env_fraction: 0.1,
        seed,
    }
}

fn check(
    gpu: &render::Gpu,
    model: &compress::Model,
    env: &Environment,
    params: &FrameParams,
    what: &str,
) -> f64 {
    let mut r = Relighter::new(&gpu.device, &gpu.queue, model, env).expect("relighter");
    r.render(&gpu.device, &gpu.queue, params).expect("render");
    let img = r.read_linear(&gpu.device, &gpu.queue).expect("readback");
    let want = cpu::render(model, env, params).expect("cpu twin");
    let (err, peak) = max_err(&img.rgb, &want);
    assert!(peak > 1e-3, "{what}: reference image is black");
    let rel = err / peak;
    assert!(
        rel <= 1e-4,
        "{what}: max error {err} = {rel:e} of peak {peak}"
    );
    rel
}

#[test]
fn gpu_matches_cpu_twin_on_hand_built_models() {
    let Some(gpu) = common::gpu() else { return };
    eprintln!("adapter: {:?}", gpu.adapter_info);
    let sky = sky_environment_with_res(&SkyParams::default(), 32);
    for seed in 1..=3 {
        let model = random_model(&spec(seed));
        for params in [
            FrameParams::default(),
            FrameParams {
                yaw_deg: 37.0,
                pitch_deg: -12.0,
                roll_deg: 5.0,
                ..Default::default()
            },
            FrameParams {
                yaw_deg: 200.0,
                accuracy: Some(0.05),
                ..Default::default()
            },
        ] {
            let rel = check(
                &gpu,
                &model,
                &sky,
                &params,
                &format!("seed {seed} {params:?}"),
            );
            eprintln!("seed {seed}: rel error {rel:e}");
        }
    }
}

#[test]
fn gpu_matches_cpu_twin_with_real_env_maps() {
    let Some(gpu) = common::gpu() else { return };
    let mut s = spec(11);
    s.cube = 16;
    s.n_global = 96;
    let model = random_model(&s);
    for name in ["potsdamer_platz_1k.hdr", "StageEnvLatLong.exr"] {
        let env = render::load_environment(&common::envmap(name)).expect("env map");
        let params = FrameParams {
            yaw_deg: 63.0,
            pitch_deg: 8.0,
            ..Default::default()
        };
        let rel = check(&gpu, &model, &env, &params, name);
        eprintln!("{name}: rel error {rel:e}");
    }
}

#[test]
fn rotation_by_360_degrees_returns_the_same_image() {
    let Some(gpu) = common::gpu() else { return };
    let model = random_model(&spec(5));
    let env = sky_environment_with_res(&SkyParams::default(), 32);
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    let base = FrameParams {
        yaw_deg: 20.0,
        pitch_deg: 10.0,
        roll_deg: -15.0,
        ..Default::default()
    };
    r.render(&gpu.device, &gpu.queue, &base).unwrap();
    let a = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    for turned in [
        FrameParams {
            yaw_deg: 380.0,
            ..base
        },
        FrameParams {
            pitch_deg: 370.0,
            ..base
        },
        FrameParams {
            roll_deg: 345.0,
            ..base
        },
    ] {
        r.render(&gpu.device, &gpu.queue, &turned).unwrap();
        let b = r.read_linear(&gpu.device, &gpu.queue).unwrap();
        let a64: Vec<[f64; 3]> = a.rgb.iter().map(|p| p.map(|v| v as f64)).collect();
        let (err, peak) = max_err(&b.rgb, &a64);
        assert!(peak > 1e-3);
        assert!(err <= 1e-5 * peak, "{turned:?}: {err} of {peak}");
    }
    // And a different angle does change the image (the check can fail).
    r.render(
        &gpu.device,
        &gpu.queue,
        &FrameParams {
            yaw_deg: 110.0,
            ..base
        },
    )
    .unwrap();
    let c = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    let a64: Vec<[f64; 3]> = a.rgb.iter().map(|p| p.map(|v| v as f64)).collect();
    let (err, peak) = max_err(&c.rgb, &a64);
    assert!(err > 1e-2 * peak);
}

#[test]
fn yaw_90_equals_the_env_map_turned_by_a_quarter_width() {
    let Some(gpu) = common::gpu() else { return };
    let path = common::envmap("potsdamer_platz_1k.hdr");
    let img = render::read_env_image(&path).unwrap();
    let (w, h) = (img.width as usize, img.height as usize);
    assert_eq!(w % 4, 0);
    let mut turned = img.clone();
    for r in 0..h {
        for c in 0..w {
            turned.rgb[r * w + c] = img.rgb[r * w + (c + w / 4) % w];
        }
    }
    let res = render::DEFAULT_ENV_RES;
    let env = Environment::from_image(&img, res, &path).unwrap();
    let env_turned = Environment::from_image(&turned, res, &path).unwrap();
    let mut s = spec(21);
    s.env_fraction = 0.3;
    let model = random_model(&s);
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    r.render(
        &gpu.device,
        &gpu.queue,
        &FrameParams {
            yaw_deg: 90.0,
            ..Default::default()
        },
    )
    .unwrap();
    let a = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    r.set_environment(&gpu.device, &gpu.queue, &env_turned)
        .unwrap();
    r.render(&gpu.device, &gpu.queue, &FrameParams::default())
        .unwrap();
    let b = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    let b64: Vec<[f64; 3]> = b.rgb.iter().map(|p| p.map(|v| v as f64)).collect();
    let (err, peak) = max_err(&a.rgb, &b64);
    assert!(peak > 1e-3);
    assert!(err <= 1e-4 * peak, "yaw 90 vs turned file: {err} of {peak}");
    // Turning the other way is not the same (the check can fail).
    r.render(
        &gpu.device,
        &gpu.queue,
        &FrameParams {
            yaw_deg: 180.0,
            ..Default::default()
        },
    )
    .unwrap();
    let c = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    let (err, _) = max_err(&c.rgb, &b64);
    assert!(err > 1e-2 * peak);
}

#[test]
fn turning_the_light_uploads_only_the_frame_uniform() {
    let Some(gpu) = common::gpu() else { return };
    let model = random_model(&spec(8));
    let env = sky_environment_with_res(&SkyParams::default(), 16);
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    let start = r.buffer_writes();
    for i in 0..5 {
        let p = FrameParams {
            yaw_deg: 15.0 * i as f32,
            exposure_ev: 0.5 * i as f32,
            ..Default::default()
        };
        r.render(&gpu.device, &gpu.queue, &p).unwrap();
    }
    assert_eq!(r.buffer_writes() - start, 5);
    assert_eq!(r.bytes_written(), 5 * 96);
    // A new accuracy rewrites the block table once.
    let p = FrameParams {
        accuracy: Some(0.1),
        ..Default::default()
    };
    let full = r
        .render(&gpu.device, &gpu.queue, &FrameParams::default())
        .unwrap();
    let s1 = r.render(&gpu.device, &gpu.queue, &p).unwrap();
    let s2 = r.render(&gpu.device, &gpu.queue, &p).unwrap();
    assert_eq!(r.buffer_writes() - start, 6 + 2 + 1);
    assert!(s1.cost_total < full.cost_total, "{s1:?} vs {full:?}");
    assert_eq!(s1.cost_total, s2.cost_total);
    assert_eq!(full.cost_total, model.cost_total());
}

#[test]
fn pass_one_matches_the_twin_with_and_without_float_atomics_and_partial_runs() {
    let Some(gpu) = common::gpu() else { return };
    // Without float atomics, pass 1 adds by compare-exchange loops (the path of a device that
    // did not ask for SHADER_FLOAT32_ATOMIC); the default device uses atomicAdd where offered.
    let plain = Gpu::new_without_features().expect("a device without optional features");
    assert!(
        !plain
            .device
            .features()
            .contains(wgpu::Features::SHADER_FLOAT32_ATOMIC)
    );
    let model = random_model(&spec(21));
    // Env cubes of 8 texels a row (one short run per row), 64 (one full run) and 72 (a full
    // run and a run of 8).
    for res in [8, 64, 72] {
        let env = sky_environment_with_res(&SkyParams::default(), res);
        let params = FrameParams {
            yaw_deg: 71.0,
            pitch_deg: 23.0,
            roll_deg: -9.0,
            ..Default::default()
        };
        for (g, what) in [(&gpu, "default device"), (&plain, "no float atomics")] {
            let rel = check(g, &model, &env, &params, &format!("env {res}, {what}"));
            eprintln!("env {res}, {what}: rel error {rel:e}");
        }
    }
}

/// The display bytes pass 3 writes (tone map, then the sRGB curve without `pow`) against the
/// CPU's exact formulas, over exposures from −10 to +6 EV (so that the pixels sweep the whole
/// curve, toe included), for an image whose rows are padded (width 40) and one whose are not
/// (width 64, the display index is the pixel's): at most one level apart, and few bytes off
/// at all (a biased curve would move many).
#[test]
fn display_output_matches_the_cpu_tone_map() {
    let Some(gpu) = common::gpu() else { return };
    let env = sky_environment_with_res(&SkyParams::default(), 16);
    for spec in [
        spec(9),
        Spec {
            width: 64,
            height: 16,
            block_sizes: vec![(16, 16), (8, 8)],
            ..spec(9)
        },
    ] {
        let model = random_model(&spec);
        let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
        let (mut off, mut total, mut lit) = (0usize, 0usize, false);
        for tm in [Tonemap::Aces, Tonemap::Reinhard, Tonemap::None] {
            for ev in [-10.0, -6.0, -3.0, -1.0, 0.0, 1.5, 3.0, 6.0] {
                let p = FrameParams {
                    exposure_ev: ev,
                    tonemap: tm,
                    yaw_deg: 30.0,
                    ..Default::default()
                };
                r.render(&gpu.device, &gpu.queue, &p).unwrap();
                let lin = r.read_linear(&gpu.device, &gpu.queue).unwrap();
                let disp = r.read_display(&gpu.device, &gpu.queue).unwrap();
                let want = render::tonemap_to_srgb8(&lin.rgb, ev, tm);
                assert_eq!(disp.len(), want.len());
                let worst = worst_u8(&disp, &want);
                assert!(worst <= 1, "{}² {tm:?} {ev} EV: off by {worst}", spec.width);
                off += disp.iter().zip(&want).filter(|(a, b)| a != b).count();
                total += disp.len();
                lit |= disp.chunks(4).any(|p| p[0] > 10);
            }
        }
        eprintln!(
            "width {}: {off} of {total} display bytes one level off",
            spec.width
        );
        assert!(lit, "display is black");
        assert!(
            off as f64 <= 0.01 * total as f64,
            "{off} of {total} bytes off by one"
        );
        let tex = r.output_texture();
        assert!(tex.usage().contains(wgpu::TextureUsages::TEXTURE_BINDING));
        drop(r.output_view_srgb());
    }
}

/// Largest difference between two RGBA8 images.
fn worst_u8(a: &[u8], b: &[u8]) -> i32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as i32 - *y as i32).abs())
        .max()
        .unwrap_or(0)
}

#[test]
fn frames_reuse_what_did_not_change_and_stay_exact() {
    let Some(gpu) = common::gpu() else { return };
    let (dev, q) = (&gpu.device, &gpu.queue);
    let model = random_model(&spec(17));
    let sky = sky_environment_with_res(&SkyParams::default(), 16);
    let mut r = Relighter::new(dev, q, &model, &sky).unwrap();
    let p1 = FrameParams {
        yaw_deg: 40.0,
        pitch_deg: 8.0,
        ..Default::default()
    };
    let twin = |p: &FrameParams, env: &Environment| cpu::render(&model, env, p).unwrap();
    let linear_ok = |r: &Relighter, p: &FrameParams, env: &Environment, what: &str| {
        let img = r.read_linear(dev, q).unwrap();
        let (err, peak) = max_err(&img.rgb, &twin(p, env));
        assert!(peak > 1e-3 && err <= 1e-4 * peak, "{what}: {err} of {peak}");
        img
    };
    let display_ok = |r: &Relighter, img: &render::Image, p: &FrameParams, what: &str| {
        let want = render::tonemap_to_srgb8(&img.rgb, p.exposure_ev, p.tonemap);
        let worst = worst_u8(&r.read_display(dev, q).unwrap(), &want);
        assert!(worst <= 1, "{what}: display off by {worst}");
    };
    let s = r.render(dev, q, &p1).unwrap();
    assert_eq!(s.stages_run, [true; 5]);
    let img1 = linear_ok(&r, &p1, &sky, "first frame");
    display_ok(&r, &img1, &p1, "first frame");

    // Exposure and tone map only: the tone map of the kept linear image.
    let p2 = FrameParams {
        exposure_ev: 1.5,
        tonemap: Tonemap::Reinhard,
        ..p1
    };
    let s = r.render(dev, q, &p2).unwrap();
    assert_eq!(s.stages_run, [false, false, false, false, true]);
    // Timestamps (lavapipe has them) cover the stages that ran and read 0 for the others.
    if dev.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
        let ms = s.pass_ms.expect("timestamps on a device that has them");
        assert_eq!(&ms[..4], &[0.0; 4]);
        assert!(ms[4].is_finite() && ms[4] >= 0.0);
        assert!(s.gpu_ms.is_some_and(|t| t.is_finite() && t >= 0.0));
    }
    let img2 = r.read_linear(dev, q).unwrap();
    assert_eq!(img2, img1);
    display_ok(&r, &img2, &p2, "exposure only");
    let before = r.read_display(dev, q).unwrap();
    assert!(
        worst_u8(
            &before,
            &render::tonemap_to_srgb8(&img1.rgb, 0.0, Tonemap::Aces)
        ) > 1
    );

    // Truncation only: L_g is reused, passes 2 and 3 run with the new k_i.
    let p3 = FrameParams {
        accuracy: Some(0.05),
        ..p2
    };
    let s = r.render(dev, q, &p3).unwrap();
    assert_eq!(s.stages_run, [false, true, true, true, true]);
    let img3 = linear_ok(&r, &p3, &sky, "truncation only");
    assert_ne!(img3, img1);
    display_ok(&r, &img3, &p3, "truncation only");

    // A new rotation runs everything.
    let p4 = FrameParams {
        yaw_deg: 41.0,
        ..p3
    };
    let s = r.render(dev, q, &p4).unwrap();
    assert_eq!(s.stages_run, [true; 5]);
    linear_ok(&r, &p4, &sky, "new rotation");

    // A new environment with the same parameters runs everything, with the new light.
    let sun = sky_environment_with_res(
        &SkyParams {
            sun_elevation_deg: 10.0,
            ..SkyParams::default()
        },
        16,
    );
    r.set_environment(dev, q, &sun).unwrap();
    let s = r.render(dev, q, &p4).unwrap();
    assert_eq!(s.stages_run, [true; 5]);
    let img5 = linear_ok(&r, &p4, &sun, "new environment");
    display_ok(&r, &img5, &p4, "new environment");

    // The same frame again only copies the output; after `invalidate` it runs every stage
    // (what a timing loop needs) and gives the same image: the same to the rounding of pass
    // 1's float atomics, whose order of addition differs from run to run (in 3 of 8 runs the
    // bits differed, by at most 7·10⁻⁸ of the peak), and within the twin's bound again.
    let s = r.render(dev, q, &p4).unwrap();
    assert_eq!(s.stages_run, [false, false, false, false, true]);
    r.invalidate();
    let s = r.render(dev, q, &p4).unwrap();
    assert_eq!(s.stages_run, [true; 5]);
    let img6 = linear_ok(&r, &p4, &sun, "after invalidate");
    let (diff, peak) = max_err(
        &img6.rgb,
        &img5
            .rgb
            .iter()
            .map(|c| c.map(f64::from))
            .collect::<Vec<_>>(),
    );
    eprintln!("after invalidate: {diff:.3e} of the peak {peak:.3e} from the first render");
    assert!(
        diff <= 1e-6 * peak,
        "after invalidate: {diff} of {peak} from the first render"
    );
}

#[test]
fn stage_profile_times_every_stage_with_work_and_leaves_the_frame_intact() {
    let Some(gpu) = common::gpu() else { return };
    let (dev, q) = (&gpu.device, &gpu.queue);
    let sky = sky_environment_with_res(&SkyParams::default(), 16);
    let p = FrameParams {
        yaw_deg: 12.0,
        ..Default::default()
    };
    for env_fraction in [0.1, 0.0] {
        let mut s = spec(29);
        s.env_fraction = env_fraction;
        let model = random_model(&s);
        let mut r = Relighter::new(dev, q, &model, &sky).unwrap();
        let ms = r.profile_stages(dev, q, &p, 2).unwrap();
        for (i, t) in ms.iter().enumerate() {
            let empty = i == 3 && env_fraction == 0.0;
            assert!(
                t.is_finite() && if empty { *t == 0.0 } else { *t > 0.0 },
                "stage {} with env fraction {env_fraction}: {t} ms",
                render::STAGES[i]
            );
        }
        // The stages ran alone after a frame with `p`: the image is still that frame's.
        let img = r.read_linear(dev, q).unwrap();
        let (err, peak) = max_err(&img.rgb, &cpu::render(&model, &sky, &p).unwrap());
        assert!(peak > 1e-3 && err <= 1e-4 * peak, "{err} of {peak}");
    }
}

#[test]
fn pixels_no_pass_writes_stay_opaque_black() {
    let Some(gpu) = common::gpu() else { return };
    let (dev, q) = (&gpu.device, &gpu.queue);
    let mut model = random_model(&spec(23));
    // Drop the last blocks: their surface pixels belong to no block and no pass writes them.
    let dropped: Vec<compress::Block> = model.blocks.split_off(model.blocks.len() - 3);
    let mut orphan = vec![false; (model.width * model.height) as usize];
    for b in &dropped {
        for &px in &model.pixels[b.pixel_offset as usize..][..b.p as usize] {
            orphan[px as usize] = model.mask[px as usize] == 1;
        }
    }
    assert!(orphan.iter().any(|&o| o));
    let sky = sky_environment_with_res(&SkyParams::default(), 16);
    let mut r = Relighter::new(dev, q, &model, &sky).unwrap();
    for (yaw, ev) in [(10.0, 3.0), (200.0, 0.0), (200.0, 6.0)] {
        let p = FrameParams {
            yaw_deg: yaw,
            exposure_ev: ev,
            ..Default::default()
        };
        r.render(dev, q, &p).unwrap();
        let lin = r.read_linear(dev, q).unwrap();
        let disp = r.read_display(dev, q).unwrap();
        let mut lit = 0;
        for (i, &o) in orphan.iter().enumerate() {
            let px = &disp[4 * i..4 * i + 4];
            if o {
                assert_eq!(px, [0, 0, 0, 255], "pixel {i} at yaw {yaw}, ev {ev}");
                assert_eq!(lin.rgb[i], [0.0; 3]);
            } else {
                lit += usize::from(px[..3].iter().any(|&c| c > 0));
                assert_eq!(px[3], 255);
            }
        }
        assert!(lit > 100, "only {lit} lit pixels");
    }
}

#[test]
fn models_split_across_storage_bindings_render_the_same() {
    let Some(_) = common::gpu() else { return };
    // A device whose storage bindings hold 64 KiB: the model must be split into chunks.
    let gpu = render::Gpu::new_limited(64 * 1024).expect("limited device");
    let mut s = spec(13);
    s.width = 64;
    s.height = 48;
    s.cube = 4;
    s.n_global = 64;
    s.max_n = 30;
    let model = random_model(&s);
    let env = sky_environment_with_res(&SkyParams::default(), 16);
    let r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    let (wc, uc) = r.chunks();
    assert!(
        wc > 1 && uc > 1,
        "expected several chunks, got {wc} W and {uc} U"
    );
    drop(r);
    check(
        &gpu,
        &model,
        &env,
        &FrameParams {
            yaw_deg: 77.0,
            ..Default::default()
        },
        "split",
    );
    // A global basis that cannot fit one binding is an error, not a clamp.
    let mut big = spec(14);
    big.cube = 16;
    big.n_global = 16;
    let model = random_model(&big);
    match Relighter::new(&gpu.device, &gpu.queue, &model, &env) {
        Err(render::RenderError::TooLarge { what, .. }) => {
            assert!(what.contains("basis"), "{what}")
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a basis larger than a binding was accepted"),
    }
}

#[test]
fn pass_2_without_a_64_kib_uniform_binding_reads_l_g_from_storage() {
    let Some(_) = common::gpu() else { return };
    // Below 64 KiB of uniform binding, pass 2 takes its storage entry point: same image.
    let gpu = Gpu::new_with_limits(AdapterPreference::Software, |l| {
        l.max_uniform_buffer_binding_size = 16 * 1024
    })
    .expect("device with 16 KiB uniform bindings");
    let model = random_model(&spec(23));
    let env = sky_environment_with_res(&SkyParams::default(), 16);
    for params in [
        FrameParams {
            yaw_deg: 41.0,
            ..Default::default()
        },
        FrameParams {
            accuracy: Some(0.05),
            ..Default::default()
        },
    ] {
        let rel = check(&gpu, &model, &env, &params, "storage L_g");
        eprintln!("storage L_g: rel error {rel:e}");
    }
}

#[test]
fn several_tiles_per_workgroup_render_the_same() {
    let Some(gpu) = common::gpu() else { return };
    // GPUs run 4 tiles of 16 invocations per workgroup: the same image as the CPU twin, for
    // any count (3 leaves a partial last workgroup), with truncation and split chunks.
    let mut s = spec(24);
    s.cube = 4;
    s.n_global = 48;
    let model = random_model(&s);
    let env = sky_environment_with_res(&SkyParams::default(), 8);
    let limited = Gpu::new_limited(20 * 1024).expect("limited device");
    for (g, tiles) in [(&gpu, 4), (&gpu, 3), (&limited, 4)] {
        for params in [
            FrameParams {
                yaw_deg: 12.0,
                ..Default::default()
            },
            FrameParams {
                accuracy: Some(0.1),
                ..Default::default()
            },
        ] {
            let mut r =
                Relighter::with_tiles_per_group(&g.device, &g.queue, &model, &env, tiles).unwrap();
            r.render(&g.device, &g.queue, &params).unwrap();
            let img = r.read_linear(&g.device, &g.queue).unwrap();
            let want = cpu::render(&model, &env, &params).unwrap();
            let (err, peak) = max_err(&img.rgb, &want);
            assert!(peak > 1e-3);
            assert!(
                err <= 1e-4 * peak,
                "{tiles} tiles per group, chunks {:?}: {err} of {peak}",
                r.chunks()
            );
            if std::ptr::eq(g, &limited) {
                let (wc, uc) = r.chunks();
                assert!(wc > 1 && uc > 1, "not split: {wc} W, {uc} U chunks");
            }
        }
    }
    for bad in [0, 17] {
        assert!(matches!(
            Relighter::with_tiles_per_group(&gpu.device, &gpu.queue, &model, &env, bad),
            Err(RenderError::BadParameter(_))
        ));
    }
}

#[test]
fn bad_models_are_clear_errors() {
    let Some(gpu) = common::gpu() else { return };
    let env = sky_environment_with_res(&SkyParams::default(), 8);
    let good = random_model(&spec(3));
    let mut cases: Vec<(&str, compress::Model)> = Vec::new();
    let mut m = good.clone();
    m.u.truncate(m.u.len() / 2);
    cases.push(("u range", m));
    let mut m = good.clone();
    m.basis.pop();
    cases.push(("basis", m));
    let mut m = good.clone();
    m.w[3] = f32::NAN;
    cases.push(("w[3]", m));
    let mut m = good.clone();
    m.pixels[0] = m.width * m.height + 5;
    cases.push(("outside", m));
    let mut m = good.clone();
    let px = m.pixels[0] as usize;
    m.mask[px] = 0;
    cases.push(("mask 0", m));
    for (word, m) in cases {
        let err = Relighter::new(&gpu.device, &gpu.queue, &m, &env)
            .err()
            .unwrap_or_else(|| panic!("{word}: accepted"));
        assert!(err.to_string().contains(word), "{word}: {err}");
        assert!(cpu::render(&m, &env, &FrameParams::default()).is_err());
    }
}

#[test]
fn a_lost_device_is_a_clear_error_on_the_next_call() {
    let Some(gpu) = common::gpu() else { return };
    let model = random_model(&spec(4));
    let env = sky_environment_with_res(&SkyParams::default(), 8);
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &env).unwrap();
    r.render(&gpu.device, &gpu.queue, &FrameParams::default())
        .unwrap();
    gpu.device.destroy();
    let started = Instant::now();
    let is_lost =
        |e: &RenderError| matches!(e, RenderError::DeviceLost(m) if m.contains("destroyed"));
    let err = r
        .render(&gpu.device, &gpu.queue, &FrameParams::default())
        .expect_err("rendered on a destroyed device");
    eprintln!("{err}");
    assert!(is_lost(&err), "render: {err}");
    let err = r.read_linear(&gpu.device, &gpu.queue).unwrap_err();
    assert!(is_lost(&err), "read_linear: {err}");
    let err = r.read_display(&gpu.device, &gpu.queue).unwrap_err();
    assert!(is_lost(&err), "read_display: {err}");
    let err = r
        .set_environment(&gpu.device, &gpu.queue, &env)
        .unwrap_err();
    assert!(is_lost(&err), "set_environment: {err}");
    let err = r
        .profile_stages(&gpu.device, &gpu.queue, &FrameParams::default(), 1)
        .unwrap_err();
    assert!(is_lost(&err), "profile_stages: {err}");
    // A new relighter on the lost device is the same error, not a panic.
    let err = Relighter::new(&gpu.device, &gpu.queue, &model, &env)
        .err()
        .expect("a relighter built on a destroyed device");
    assert!(is_lost(&err), "new: {err}");
    // No call waited for the GPU timeout.
    assert!(
        started.elapsed() < Duration::from_secs(20),
        "took {:?}",
        started.elapsed()
    );
}

#[test]
fn buffers_larger_than_the_device_allows_are_clear_errors() {
    let Some(_) = common::gpu() else { return };
    // A device whose buffers may hold at most 256 KiB.
    let cap = 256 * 1024;
    let gpu = Gpu::new_with_limits(AdapterPreference::Software, |l| l.max_buffer_size = cap)
        .expect("device with a small max_buffer_size");
    assert_eq!(gpu.device.limits().max_buffer_size, cap);
    // Limits beyond the adapter's: the device is refused with a clear error.
    match Gpu::new_with_limits(AdapterPreference::Software, |l| {
        l.max_buffer_size = u64::MAX
    }) {
        Err(RenderError::RequestDevice { adapter, reason }) => {
            eprintln!("{adapter}: {reason}");
            assert!(!reason.is_empty());
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a device with u64::MAX buffers was created"),
    }
    let small_env = sky_environment_with_res(&SkyParams::default(), 8);
    // A basis V_gᵀ of 48 × 1536 floats (288 KiB) cannot be one buffer.
    let mut s = spec(21);
    s.cube = 16;
    let model = random_model(&s);
    match Relighter::new(&gpu.device, &gpu.queue, &model, &small_env) {
        Err(RenderError::TooLarge { what, bytes, limit }) => {
            assert!(what.contains("basis"), "{what}");
            assert!(bytes > limit && limit == cap, "{bytes} {limit}");
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a basis larger than max_buffer_size was accepted"),
    }
    // A model that fits renders; an env cube of 6 · 64² texels (384 KiB of directions) does
    // not fit, and the relighter keeps its old environment.
    let model = random_model(&spec(22));
    let mut r = Relighter::new(&gpu.device, &gpu.queue, &model, &small_env).unwrap();
    let big_env = sky_environment_with_res(&SkyParams::default(), 64);
    let err = r
        .set_environment(&gpu.device, &gpu.queue, &big_env)
        .unwrap_err();
    assert!(
        matches!(&err, RenderError::TooLarge { what, .. } if what.contains("env")),
        "{err}"
    );
    r.render(&gpu.device, &gpu.queue, &FrameParams::default())
        .unwrap();
    let img = r.read_linear(&gpu.device, &gpu.queue).unwrap();
    let want = cpu::render(&model, &small_env, &FrameParams::default()).unwrap();
    let (e, peak) = max_err(&img.rgb, &want);
    assert!(e <= 1e-4 * peak, "after the refused upload: {e} of {peak}");
}

/// A model whose `V_g` selects the lit lights (`image-adaptive`) takes `project_gather` in pass
/// 1 and matches the twin, which gathers in f64.
#[test]
fn a_selection_basis_matches_the_cpu_twin() {
    let Some(gpu) = common::gpu() else { return };
    let (w, h, cube) = (24usize, 16usize, 4usize);
    let l = 6 * cube * cube;
    // Smooth shading with a hard shadow edge per light; the last lights are never seen, so the
    // lit set is a strict subset.
    let t: Vec<f32> = (0..w * h * l)
        .map(|i| {
            let (p, j) = (i / l, i % l);
            let x = p % w;
            if j >= l - 10 || x < j * w / l {
                0.0
            } else {
                (0.02 * (1.0 + (j % 7) as f64) * (1.0 + 0.3 * ((p / w) as f64).sin())) as f32
            }
        })
        .collect();
    let source = compress::DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask: Vec::new(),
    };
    let names: Vec<String> = (0..8).map(|k| format!("sun {k}")).collect();
    let radiance: Vec<f32> = (0..8 * l)
        .map(|i| if i % l == (i / l) * 11 { 1.0 } else { 0.0 })
        .collect();
    let probes = compress::accuracy::ProbeSet::new(l, names, radiance).unwrap();
    let settings = compress::CompressSettings {
        method: compress::Method::ImageAdaptive,
        tile: 16,
        ..Default::default()
    };
    let (mut model, _) = compress::compress_image(&source, &settings, &probes, &|_| {}).unwrap();
    assert!(!model.lit.is_empty() && model.lit.len() < l);
    model.albedo = vec![[0.8, 0.6, 0.4]; w * h];
    model.normal = vec![[0.0, 0.0, 1.0]; w * h];
    let sky = sky_environment_with_res(&SkyParams::default(), 32);
    for params in [
        FrameParams::default(),
        FrameParams {
            yaw_deg: 123.0,
            pitch_deg: 20.0,
            ..Default::default()
        },
    ] {
        check(
            &gpu,
            &model,
            &sky,
            &params,
            &format!("selection basis {params:?}"),
        );
    }
}
