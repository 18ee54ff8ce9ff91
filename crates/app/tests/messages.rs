//! Messages that say what is wrong: bad flags are named, a closed stdout is a normal end,
//! extreme exposures saturate, and non-finite input is refused on every path.

mod common;

use std::io::Read;
use std::process::Stdio;

use common::{failure, relight, run, small_model, success};

/// stderr of a run refused by clap (exit status 2), which names the flag.
fn refused(args: &[&str]) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}:\n{err}");
    err
}

#[test]
fn bad_numbers_name_their_flag() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = small_model(dir.path());
    let m = model.to_str().unwrap();
    let png = dir.path().join("x.png");
    let p = png.to_str().unwrap();
    for (flag, value) in [
        ("--yaw", "nan"),
        ("--pitch", "inf"),
        ("--roll", "-inf"),
        ("--exposure", "nan"),
        ("--exposure", "1e39"),
        ("--sun-elevation", "nan"),
        ("--sun-elevation", "1000"),
        ("--sun-azimuth", "inf"),
        ("--accuracy", "nan"),
    ] {
        for cpu in [true, false] {
            let mut args = vec!["render", m, "-o", p, flag, value];
            if cpu {
                args.push("--cpu");
            }
            let err = refused(&args);
            assert!(err.contains(flag), "{args:?}: {err}");
            assert!(!err.contains("damaged"), "{args:?}: {err}");
        }
    }
    assert!(!png.exists());
    let out = dir.path().join("v.relight");
    let o = out.to_str().unwrap();
    let err = failure(
        &run(&["bake", "default", "--res", "abc", "-o", o]),
        "--res abc",
    );
    assert!(
        err.contains("--res abc") && err.contains("not a whole number"),
        "{err}"
    );
    let err = failure(
        &run(&["bake", "default", "--res", "4294967297", "-o", o]),
        "--res",
    );
    assert!(err.contains("--res") && err.contains("too large"), "{err}");
    assert!(!err.contains("target type"), "{err}");
    let err = failure(
        &run(&["bake", "default", "--cube", "4294967296", "-o", o]),
        "--cube",
    );
    assert!(
        err.contains("--cube 4294967296") && !err.contains("18446744073709551615"),
        "{err}"
    );
    let err = refused(&["bake", "default", "--up", "0,0,0", "-o", o]);
    assert!(err.contains("--up") && err.contains("zero"), "{err}");
    let err = refused(&["bake", "default", "--texel-samples", "99999999999", "-o", o]);
    assert!(err.contains("--texel-samples"), "{err}");
    assert!(!out.exists());
}

/// `RELIGHT_MEMORY_LIMIT` takes the usual suffixes; a bad one says which forms it takes.
#[test]
fn memory_limits_take_the_usual_suffixes() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    for (limit, fits) in [
        ("10MB", false),
        ("8G", true),
        ("512MiB", true),
        ("1.5 GiB", true),
    ] {
        let size = if fits { ["16", "2"] } else { ["256", "32"] };
        let out = relight()
            .args([
                "bake", "default", "--res", size[0], "--cube", size[1], "-q", "-o",
            ])
            .arg(&o)
            .env("RELIGHT_MEMORY_LIMIT", limit)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("not a positive size"), "{limit}: {err}");
        if fits {
            assert!(out.status.success(), "{limit}: {err}");
        } else {
            assert!(err.contains("needs at least"), "{limit}: {err}");
        }
    }
    let out = relight()
        .args(["bake", "default", "-o"])
        .arg(&o)
        .env("RELIGHT_MEMORY_LIMIT", "8 parsecs")
        .output()
        .unwrap();
    let err = failure(&out, "a bad memory limit");
    assert!(
        err.contains("RELIGHT_MEMORY_LIMIT") && err.contains("KiB"),
        "{err}"
    );
}

/// An OS error is said once; `--env` naming a folder says so.
#[test]
fn errors_say_what_is_wrong_once() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = small_model(dir.path());
    let d = dir.path().to_str().unwrap();
    let err = failure(&run(&["info", d]), "info DIR");
    assert_eq!(err.matches("os error 21").count(), 1, "{err}");
    let png = dir.path().join("x.png");
    let args = ["render", model.to_str().unwrap(), "--cpu", "--env", d, "-o"];
    let err = failure(
        &relight().args(args).arg(&png).output().unwrap(),
        "--env DIR",
    );
    assert!(err.contains("is a folder") && !err.contains("'.'"), "{err}");
    let err = failure(
        &relight()
            .args(["bake", "/nonexistent/cb.glb", "-o"])
            .arg(dir.path().join("a.relight"))
            .output()
            .unwrap(),
        "a missing scene",
    );
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
}

/// A reader that closes stdout before the command prints (`| head -1`) is a normal end.
#[test]
fn a_closed_stdout_is_a_normal_end() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = small_model(dir.path());
    let m = model.to_str().unwrap();
    let png = dir.path().join("x.png");
    let bake_out = dir.path().join("b.relight");
    let cases: Vec<Vec<&str>> = vec![
        vec!["info", m],
        vec!["info", m, "--json"],
        vec!["render", m, "--cpu", "--json", "-o", png.to_str().unwrap()],
        vec![
            "bake",
            "default",
            "--res",
            "16",
            "--cube",
            "2",
            "-q",
            "--json",
            "-o",
            bake_out.to_str().unwrap(),
        ],
    ];
    for args in cases {
        let mut child = relight()
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Closed before the command has read its input, so every write to it fails.
        drop(child.stdout.take());
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        let status = child.wait().unwrap();
        assert!(status.success(), "{args:?}: {status:?}\n{err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// `--tolerance 1` lets a Frobenius model drop everything; `info` says so instead of a ratio
/// of 10¹². (The image tolerance must be below 1.)
#[test]
fn a_model_with_nothing_left_is_described_plainly() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    let o = o.to_str().unwrap();
    success(
        &run(&[
            "bake",
            "default",
            "--method",
            "adaptive",
            "--res",
            "16",
            "--cube",
            "2",
            "-q",
            "--tolerance",
            "1",
            "-o",
            o,
        ]),
        "a bake at tolerance 1",
    );
    let info = run(&["info", o]);
    success(&info, "info");
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(!text.contains("000000000"), "{text}");
}

/// Extreme exposures saturate (white for ACES and Reinhard, not black), `--exposure` with an
/// EXR output is warned about, and `--reference` refuses a T with a NaN.
#[test]
fn exposure_and_reference_edges() {
    let dir = tempfile::tempdir().unwrap();
    let (model, raw) = small_model(dir.path());
    let m = model.to_str().unwrap();
    // The GPU (unless RELIGHT_NO_GPU says there is none) and the CPU twin alike.
    let paths: &[&[&str]] = if render::gpu_tests_disabled() {
        &[&["--cpu"]]
    } else {
        &[&["--cpu"], &[]]
    };
    for path in paths {
        for tonemap in ["aces", "reinhard"] {
            for ev in ["200", "1000"] {
                let png = dir.path().join(format!("{tonemap}{ev}{}.png", path.len()));
                let p = png.to_str().unwrap();
                let mut args = vec!["render", m, "--exposure", ev, "--tonemap", tonemap, "-o", p];
                args.extend_from_slice(path);
                success(&run(&args), "an extreme exposure");
                let img = image::open(&png).unwrap().to_rgba8();
                let white = img.pixels().filter(|px| px.0 == [255; 4]).count();
                let black = img.pixels().filter(|px| px.0[..3] == [0, 0, 0]).count();
                // The surface pixels saturate; only the background (no light at all) is black.
                assert!(white > black, "{args:?}: {white} white, {black} black");
                assert_eq!(white + black, img.pixels().len(), "{args:?}: not saturated");
            }
        }
    }
    let exr = dir.path().join("x.exr");
    let out = run(&[
        "render",
        m,
        "--cpu",
        "--exposure",
        "2",
        "-o",
        exr.to_str().unwrap(),
    ]);
    let err = success(&out, "an EXR with an exposure");
    assert!(
        err.contains("warning") && err.contains("--exposure"),
        "{err}"
    );

    let mut bytes = std::fs::read(&raw).unwrap();
    let at = bytes.len() - 4 * 5;
    bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let bad = dir.path().join("bad.npy");
    std::fs::write(&bad, &bytes).unwrap();
    let png = dir.path().join("r.png");
    let out = relight()
        .args(["render", m, "--cpu", "--reference"])
        .arg(&bad)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    let err = failure(&out, "--reference with a NaN");
    assert!(
        err.contains("bad.npy") && err.contains("NaN") && err.contains("finite"),
        "{err}"
    );
}

/// What the glTF loader refuses to read (here a texture at `/dev/zero`, outside the scene's
/// folder) is a warning the bake prints, even with `-q`, not a silent change of the model.
#[test]
fn loader_warnings_are_printed() {
    let dir = tempfile::tempdir().unwrap();
    let tri: Vec<u8> = [0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(dir.path().join("tri.bin"), tri).unwrap();
    let gltf = r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],
        "nodes":[{"mesh":0}],
        "meshes":[{"primitives":[{"attributes":{"POSITION":0},"material":0}]}],
        "materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],
        "textures":[{"source":0}],"images":[{"uri":"/dev/zero"}],
        "buffers":[{"byteLength":36,"uri":"tri.bin"}],
        "bufferViews":[{"buffer":0,"byteLength":36}],
        "accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3",
        "min":[0,0,0],"max":[1,1,0]}]}"#;
    let scene = dir.path().join("s.gltf");
    std::fs::write(&scene, gltf).unwrap();
    let out = dir.path().join("s.relight");
    let args = [
        "bake",
        scene.to_str().unwrap(),
        "--res",
        "8",
        "--cube",
        "1",
        "-q",
        "-o",
    ];
    let err = success(
        &relight().args(args).arg(&out).output().unwrap(),
        "the bake",
    );
    assert!(
        err.contains("warning: image 0") && err.contains("--allow-outside-paths"),
        "{err}"
    );
}

/// An environment so bright (values near `f32::MAX`) that the GPU's f32 frame overflows is
/// named as that, not called damaged; the CPU twin, which sums in f64, renders it.
#[test]
fn an_overflowing_environment_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = small_model(dir.path());
    let env = dir.path().join("bright.exr");
    let (width, height) = (16, 8);
    let rgb = vec![[3e38f32; 3]; (width * height) as usize];
    render::save_exr(&env, &render::Image { width, height, rgb }).unwrap();
    let png = dir.path().join("x.png");
    let args = [
        "render",
        model.to_str().unwrap(),
        "--env",
        env.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ];
    success(&run(&[&args[..], &["--cpu"]].concat()), "the CPU twin");
    assert!(png.exists());
    std::fs::remove_file(&png).unwrap();
    // The GPU, unless RELIGHT_NO_GPU says there is none.
    if !render::gpu_tests_disabled() {
        let err = failure(&run(&args), "the GPU frame");
        assert!(
            err.contains("overflows f32") && err.contains("too bright") && !err.contains("damaged"),
            "{err}"
        );
        assert!(!png.exists());
    }
}
