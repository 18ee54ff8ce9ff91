//! CPU-only tests: env-map files (real ones from assets/envmaps and bad ones), output files,
//! the CPU twin against an explicit product, and run-time truncation.

mod common;

use std::f64::consts::PI;
use std::path::PathBuf;

use common::{Spec, random_model};
use cubemap::Cubemap;
use render::env::{Environment, rotation, sky_environment_with_res};
use render::{FrameParams, Image, RenderError, SkyParams, cpu, keep_counts};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("render-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn lat_long_integral(img: &render::EnvImage) -> [f64; 3] {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut acc = [0.0; 3];
    for r in 0..h {
        let (t0, t1) = (PI * r as f64 / h as f64, PI * (r + 1) as f64 / h as f64);
        let dw = 2.0 * PI / w as f64 * (t0.cos() - t1.cos());
        for c in 0..w {
            for k in 0..3 {
                acc[k] += img.rgb[r * w + c][k] as f64 * dw;
            }
        }
    }
    acc
}

#[test]
fn real_env_map_projection_keeps_its_energy() {
    let path = common::envmap("spiaggia_di_mondello_1k.hdr");
    let img = render::read_env_image(&path).unwrap();
    assert_eq!(img.width, 2 * img.height);
    let source = lat_long_integral(&img);
    let env = Environment::from_image(&img, 64, &path).unwrap();
    let cube = Cubemap::new(16);
    for rot in [rotation(0.0, 0.0, 0.0), rotation(123.0, 31.0, -7.0)] {
        let l = env.project(&cube, rot);
        for k in 0..3 {
            let got: f64 = l
                .iter()
                .zip(cube.solid_angles())
                .map(|(v, w)| v[k] * w)
                .sum();
            assert!(
                (got / source[k] - 1.0).abs() < 1e-9,
                "{k}: {got} vs {}",
                source[k]
            );
        }
    }
}

#[test]
fn bad_env_files_are_clear_errors() {
    // Written with our own EXR writer, read back through the loader.
    let cases: [(&str, u32, u32, f32, &str); 4] = [
        ("nan.exr", 8, 4, f32::NAN, "NaN"),
        ("inf.exr", 8, 4, f32::INFINITY, "infinite"),
        ("neg.exr", 8, 4, -0.5, "negative"),
        ("aspect.exr", 9, 4, 1.0, "neither"),
    ];
    for (name, w, h, v, word) in cases {
        let mut rgb = vec![[0.5f32; 3]; (w * h) as usize];
        rgb[3][1] = v;
        let p = temp(name);
        render::save_exr(
            &p,
            &Image {
                width: w,
                height: h,
                rgb,
            },
        )
        .unwrap();
        let err = render::load_environment(&p).expect_err("accepted a bad env map");
        assert!(
            matches!(err, RenderError::BadEnvironment { .. }),
            "{name}: {err}"
        );
        assert!(err.to_string().contains(word), "{name}: {err}");
    }
    let missing = render::load_environment(&temp("missing.hdr"))
        .err()
        .unwrap();
    assert!(matches!(missing, RenderError::Read { .. }), "{missing}");
    let p = temp("env.png");
    std::fs::write(&p, b"not an env map").unwrap();
    assert!(render::load_environment(&p).is_err());
}

#[test]
fn exr_and_png_outputs_round_trip() {
    let (w, h) = (7u32, 5u32);
    let rgb: Vec<[f32; 3]> = (0..w * h)
        .map(|i| [i as f32 * 0.25, 1e3, 1e-4 * i as f32])
        .collect();
    let img = Image {
        width: w,
        height: h,
        rgb: rgb.clone(),
    };
    let p = temp("out.exr");
    render::save_exr(&p, &img).unwrap();
    let back = render::read_env_image(&p).err();
    // 7×5 is no env map, but the pixels must read back bit-exact through exr directly.
    assert!(back.is_some());
    let read = exr::prelude::read_first_rgba_layer_from_file(
        &p,
        |res, _| vec![[0.0f32; 3]; res.width() * res.height()],
        move |px: &mut Vec<[f32; 3]>, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * w as usize + pos.x()] = [r, g, b];
        },
    )
    .unwrap();
    assert_eq!(read.layer_data.channel_data.pixels, rgb);
    let bytes: Vec<u8> = (0..w * h * 4).map(|i| (i * 7 % 256) as u8).collect();
    let p = temp("out.png");
    render::save_png(&p, w, h, &bytes).unwrap();
    let png = image::open(&p).unwrap().into_rgba8();
    assert_eq!(png.into_raw(), bytes);
    assert!(render::save_png(&p, w, h, &bytes[1..]).is_err());
    // No temporary files are left beside the outputs.
    let leftovers = std::fs::read_dir(p.parent().unwrap())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".tmp-")
        })
        .count();
    assert_eq!(leftovers, 0);
}

#[test]
fn cpu_twin_equals_the_explicit_product() {
    // B_x = a_x ⊙ (U_i W_i V_gᵀ L)_x formed as a full row of T̃ = U W V_gᵀ per pixel.
    let model = random_model(&Spec {
        width: 12,
        height: 10,
        cube: 4,
        n_global: 20,
        block_sizes: vec![(4, 4), (8, 2)],
        max_n: 9,
        env_fraction: 0.2,
        seed: 99,
    });
    let env = sky_environment_with_res(&SkyParams::default(), 16);
    let params = FrameParams {
        yaw_deg: 40.0,
        pitch_deg: 15.0,
        ..Default::default()
    };
    let got = cpu::render(&model, &env, &params).unwrap();
    let rot = params.rotation();
    let cube = Cubemap::new(4);
    let l = env.project(&cube, rot);
    let (n_g, lights) = (model.n_global as usize, model.lights());
    let mut want = vec![[0.0f64; 3]; got.len()];
    for b in &model.blocks {
        let n = b.n as usize;
        for q in 0..b.p as usize {
            let px = model.pixels[b.pixel_offset as usize + q] as usize;
            let mut acc = [0.0; 3];
            for j in 0..lights {
                let mut t = 0.0;
                for k in 0..n {
                    let u = model.u[b.u_offset as usize + q * n + k] as f64;
                    for m in 0..n_g {
                        t += u
                            * model.w[b.w_offset as usize + k * n_g + m] as f64
                            * model.basis[j * n_g + m] as f64;
                    }
                }
                for c in 0..3 {
                    acc[c] += t * l[j][c];
                }
            }
            let a = model.albedo[px];
            want[px] = [
                acc[0] * a[0] as f64,
                acc[1] * a[1] as f64,
                acc[2] * a[2] as f64,
            ];
        }
    }
    for (i, m) in model.mask.iter().enumerate() {
        if *m == 0 {
            let v = model.normal[i];
            let d = glam::DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            want[i] = env.radiance(rot.transpose() * d);
        }
    }
    let peak = want.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(peak > 1e-3);
    for (g, w) in got.iter().zip(&want) {
        for c in 0..3 {
            assert!((g[c] - w[c]).abs() <= 1e-10 * peak, "{g:?} vs {w:?}");
        }
    }
}

#[test]
fn truncation_keeps_the_smallest_count_within_the_fraction() {
    let mut model = random_model(&Spec {
        width: 8,
        height: 8,
        cube: 2,
        n_global: 4,
        block_sizes: vec![(8, 8)],
        max_n: 4,
        env_fraction: 0.0,
        seed: 1,
    });
    // One block with σ = 4, 2, 1, 1: σ² = 16, 4, 1, 1 (total 22).
    model.blocks.truncate(1);
    let b = &mut model.blocks[0];
    b.n = 4;
    b.sigma_offset = 0;
    model.sigma = vec![4.0, 2.0, 1.0, 1.0];
    let k = |a: Option<f32>| keep_counts(&model, a)[0];
    assert_eq!(k(None), 4);
    assert_eq!(k(Some(0.0)), 4);
    assert_eq!(k(Some(1.0 / 22.0)), 3); // drop the last (1)
    assert_eq!(k(Some(2.0 / 22.0)), 2); // drop 1 + 1
    assert_eq!(k(Some(5.9 / 22.0)), 2); // 6/22 is not yet allowed
    assert_eq!(k(Some(6.0 / 22.0)), 1);
    assert_eq!(k(Some(1.0)), 0);
}

#[test]
fn background_pixels_see_the_lat_long_where_documented() {
    // A dark lat-long with a bright red patch at the centre column (−Z) and a green one at
    // three quarters of the width (+X), both on the horizon.
    let (w, h) = (256usize, 128usize);
    let mut img = render::EnvImage {
        width: w as u32,
        height: h as u32,
        rgb: vec![[0.01; 3]; w * h],
    };
    for r in h / 2 - 4..h / 2 + 4 {
        for c in 0..8 {
            img.rgb[r * w + w / 2 - 4 + c] = [50.0, 0.0, 0.0];
            img.rgb[r * w + 3 * w / 4 - 4 + c] = [0.0, 50.0, 0.0];
        }
    }
    let env = Environment::from_image(&img, 64, std::path::Path::new("<test>")).unwrap();
    // Four background pixels looking at −Z, +X, −X and +Y.
    let model = compress::Model {
        width: 4,
        height: 1,
        cube: 2,
        n_global: 1,
        basis: vec![0.0; 24],
        albedo: vec![[1.0; 3]; 4],
        mask: vec![0; 4],
        normal: vec![
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
        ],
        ..Default::default()
    };
    let img0 = cpu::render(&model, &env, &FrameParams::default()).unwrap();
    assert!(
        img0[0][0] > 10.0 && img0[0][1] < 1.0,
        "−Z sees {:?}",
        img0[0]
    );
    assert!(
        img0[1][1] > 10.0 && img0[1][0] < 1.0,
        "+X sees {:?}",
        img0[1]
    );
    assert!(
        img0[2][0] < 1.0 && img0[2][1] < 1.0,
        "−X sees {:?}",
        img0[2]
    );
    assert!(
        img0[3][0] < 1.0 && img0[3][1] < 1.0,
        "+Y sees {:?}",
        img0[3]
    );
    // Yaw 90° brings the −Z light round to −X (and +X's to −Z).
    let turned = FrameParams {
        yaw_deg: 90.0,
        ..Default::default()
    };
    let img1 = cpu::render(&model, &env, &turned).unwrap();
    assert!(img1[2][0] > 10.0, "−X after yaw 90 sees {:?}", img1[2]);
    assert!(img1[0][1] > 10.0, "−Z after yaw 90 sees {:?}", img1[0]);
}

/// A DWA-compressed EXR whose section header declares an absurd size (the exr decoder would ask
/// for 2⁵⁶ bytes) is refused before decoding, naming DWA.
#[test]
fn dwa_compressed_exr_is_refused_before_decoding() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/regressions/env_exr/env_exr_dwa_section_size.exr");
    let bytes = std::fs::read(&path).expect("the regression input is in the repository");
    match render::env::decode_env_image(&bytes, &path) {
        Err(e @ RenderError::Read { .. }) => {
            assert!(e.to_string().contains("DWA"), "{e}")
        }
        other => panic!("expected a read error naming DWA, got {:?}", other.err()),
    }
}

/// EXR headers that declare far more pixels than their few hundred bytes could hold (the exr
/// decoder would allocate 1.8 GB for the 542-byte file) are refused from the header, naming the
/// declared size and the file size.
#[test]
fn exr_declaring_more_pixels_than_its_bytes_hold_is_refused() {
    for name in ["env_exr_slow_542_bytes.exr", "env_exr_slow_16777409x4.exr"] {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fuzz/regressions/env_exr")
            .join(name);
        let bytes = std::fs::read(&path).expect("the regression input is in the repository");
        match render::env::decode_env_image(&bytes, &path) {
            Err(e @ RenderError::Read { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("pixels per byte")
                        && msg.contains(&format!("{} bytes", bytes.len())),
                    "{name}: {msg}"
                )
            }
            other => panic!("{name}: expected a read error, got {:?}", other.err()),
        }
    }
}

/// Two-part EXRs whose offset table sends the reader of the RGB part to chunks of the other
/// part are read errors, never panics: the fuzzer's input (exr 1.74 trips a
/// debug assertion on it, and in release builds decodes such a chunk with the wrong part's
/// header), and the two-part seed with its RGB part's table pointed at the luma part's chunks,
/// which only the check in `decode_env_image` catches (its error names the parts). The
/// undamaged seed still reads its RGB part.
#[test]
fn exr_chunks_listed_under_another_part_are_refused() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    for (name, says) in [
        ("env_exr_chunk_of_another_layer.exr", ""),
        (
            "env_exr_offset_table_to_another_part.exr",
            "a chunk of part 0 is listed in the offset table of part 1",
        ),
    ] {
        let path = dir.join("regressions/env_exr").join(name);
        let bytes = std::fs::read(&path).expect("the regression input is in the repository");
        match render::env::decode_env_image(&bytes, &path) {
            Err(e @ RenderError::Read { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(says), "{name}: {msg}");
            }
            other => panic!(
                "{name}: expected a read error, got {:?}",
                other.map(|i| (i.width, i.height))
            ),
        }
    }
    let seed = dir.join("seeds/env_exr/two_layers_8x4.exr");
    let img = render::env::decode_env_image(&std::fs::read(&seed).unwrap(), &seed).unwrap();
    assert_eq!((img.width, img.height), (8, 4));
}

/// An EXR whose header holds every standard attribute the `exr` crate knows (each with its
/// expected type: key codes, time codes, matrices, previews, chromaticities, a view list) and a
/// custom attribute of every other value type reads as its plain 8×4 RGB image: the loader only
/// looks at the channels, windows and compression. (The fuzz seed `seedgen` writes for the
/// header parser's attribute arms.)
#[test]
fn an_exr_with_every_attribute_type_reads_as_its_image() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/seeds/env_exr/all_attributes_8x4.exr");
    let bytes = std::fs::read(&path).expect("the seed is in the repository");
    let img = render::env::decode_env_image(&bytes, &path).unwrap();
    assert_eq!((img.width, img.height), (8, 4));
    // seedgen's values: flat rows of 0.5 + 0.25 c, one bright texel at (1, 1).
    let at = |x: usize, y: usize| img.rgb[y * img.width as usize + x];
    assert_eq!(at(0, 0), [0.5, 0.75, 1.0]);
    assert_eq!(at(1, 1), [400.0, 401.0, 402.0]);
}
