//! The `relight` binary end to end: bake → info → render, the `--json` keys of docs/design.md
//! §9, and clear errors on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn relight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_relight"))
        .args(args)
        .output()
        .expect("the relight binary runs")
}

fn ok_json(args: &[&str]) -> Value {
    let out = relight(args);
    assert!(
        out.status.success(),
        "relight {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("--json prints JSON on stdout")
}

fn failure(args: &[&str]) -> String {
    let out = relight(args);
    assert!(!out.status.success(), "relight {args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !err.contains("panicked"),
        "relight {args:?} panicked:\n{err}"
    );
    err
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("relight-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn data(rel: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets")
        .join(rel);
    assert!(p.exists(), "test data {} missing", p.display());
    p.display().to_string()
}

#[test]
fn bake_info_render_round_trip() {
    let model = tmp("default.relight");
    let raw = tmp("default.npy");
    let (m, r) = (model.to_str().unwrap(), raw.to_str().unwrap());
    let bake = ok_json(&[
        "bake",
        "default",
        "--res",
        "32",
        "--cube",
        "8",
        "--tolerance",
        "0.05",
        "-o",
        m,
        "--raw",
        r,
        "--json",
        "--quiet",
    ]);
    for key in [
        "width",
        "height",
        "cube",
        "lights",
        "N",
        "method",
        "tolerance",
        "blocks",
        "cost_per_pixel",
        "cost_total",
        "rel_error",
        "global_pca_cost_per_pixel",
        "bytes",
        "seconds",
        "rays",
        "effects",
    ] {
        assert!(!bake[key].is_null(), "bake --json lacks `{key}`: {bake}");
    }
    assert_eq!(bake["lights"], 6 * 8 * 8);
    assert!(bake["rel_error"].as_f64().unwrap() <= 0.05 + 1e-9);
    for effect in ["shadows", "glossy", "interreflection"] {
        let e = &bake["effects"][effect];
        assert!(
            e["on"].is_boolean() && e["reason"].is_string(),
            "effect {effect}: {e}"
        );
    }
    // The default scene has a blocker over a ground plane and a glossy sphere.
    assert_eq!(bake["effects"]["shadows"]["on"], true);
    assert_eq!(bake["effects"]["glossy"]["on"], true);
    // Its interreflection (about 14 % of the direct light) is above a third of ε = 0.05.
    let inter = &bake["effects"]["interreflection"];
    assert_eq!(inter["on"], true, "{inter}");
    assert!(
        inter["reason"]
            .as_str()
            .unwrap()
            .contains("a third of the image tolerance")
    );

    let info = ok_json(&["info", m, "--json"]);
    assert_eq!(info["N"], bake["N"]);
    assert_eq!(info["blocks"], bake["blocks"]);
    assert_eq!(info["cost_per_pixel"], bake["cost_per_pixel"]);

    let png = tmp("default.png");
    let env = data("envmaps/potsdamer_platz_1k.hdr");
    let cpu = ok_json(&[
        "render",
        m,
        "--env",
        &env,
        "--cpu",
        "--reference",
        r,
        "-o",
        png.to_str().unwrap(),
        "--json",
    ]);
    let e = cpu["rel_error"]
        .as_f64()
        .expect("render --reference reports rel_error");
    assert!(e < 0.1, "relit image error {e} against T·L");
    // The image error the bake reports holds under its probes when measured against T (the
    // floor there comes from the exact mean, the bake's from a sample: 10 % margin) ...
    let reported = bake["image_error"]["worst"]
        .as_f64()
        .expect("bake reports image_error");
    assert!(reported <= 0.05, "bake's image error {reported}");
    let measured = cpu["probe_error"]["worst"].as_f64().unwrap();
    assert!(
        measured <= 0.055,
        "measured image error {measured} (bake said {reported})"
    );
    // ... and suns drawn with another seed, which the bake never saw, stay within 3 ε (on the
    // default scene at 256², R = 32 they stay within 1.4 ε).
    let fresh = ok_json(&[
        "render",
        m,
        "--cpu",
        "--reference",
        r,
        "--probe-seed",
        "99",
        "-o",
        png.to_str().unwrap(),
        "--json",
    ]);
    let worst = fresh["probe_error"]["worst"].as_f64().unwrap();
    assert!(worst <= 0.15, "fresh suns: worst image error {worst}");
    let img = std::fs::read(&png).unwrap();
    assert_eq!(&img[1..4], b"PNG");

    let exr = tmp("default.exr");
    let gpu = ok_json(&[
        "render",
        m,
        "--yaw",
        "90",
        "-o",
        exr.to_str().unwrap(),
        "--json",
    ]);
    for key in [
        "width",
        "height",
        "adapter",
        "backend",
        "frame_ms",
        "cost_per_pixel",
    ] {
        assert!(!gpu[key].is_null(), "render --json lacks `{key}`: {gpu}");
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    let err = failure(&[
        "bake",
        "/nonexistent/scene.glb",
        "-o",
        tmp("x.relight").to_str().unwrap(),
    ]);
    assert!(err.contains("scene.glb"), "{err}");

    let err = failure(&[
        "bake",
        "default",
        "--res",
        "200000",
        "-o",
        tmp("y.relight").to_str().unwrap(),
    ]);
    assert!(
        err.to_lowercase().contains("memory") || err.contains("GiB"),
        "{err}"
    );

    // A compression that cannot fit is refused before any work starts, with the estimate.
    let out = Command::new(env!("CARGO_BIN_EXE_relight"))
        .args(["bake", "default", "--res", "256", "--cube", "32", "-o"])
        .arg(tmp("z.relight"))
        .env("RELIGHT_MEMORY_LIMIT", "64M")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("needs at least") && err.contains("0.06 GiB") && err.contains("GiB"),
        "{err}"
    );
    assert!(
        !err.contains("effect plan"),
        "work started before the refusal: {err}"
    );
    assert!(!tmp("z.relight").exists() && !tmp("z.relight.partial").exists());

    let truncated = tmp("truncated.relight");
    std::fs::write(&truncated, b"RELIGHT\0 not really a model").unwrap();
    let err = failure(&["info", truncated.to_str().unwrap()]);
    assert!(err.contains("truncated.relight"), "{err}");

    let err = failure(&[
        "render",
        truncated.to_str().unwrap(),
        "-o",
        tmp("z.png").to_str().unwrap(),
    ]);
    assert!(err.contains("truncated.relight"), "{err}");
    assert!(
        !tmp("z.png").exists(),
        "a failed render left an image behind"
    );
}

/// The image tolerance holds on real scenes too: the bake's reported error under its probes,
/// measured again against the uncompressed T, and suns of another seed within 3 ε.
#[test]
fn the_image_tolerance_holds_on_real_scenes() {
    for scene in ["scenes/Suzanne/Suzanne.gltf", "scenes/TransmissionTest.glb"] {
        let name = Path::new(scene).file_stem().unwrap().to_str().unwrap();
        let model = tmp(&format!("{name}.relight"));
        let raw = tmp(&format!("{name}.npy"));
        let png = tmp(&format!("{name}.png"));
        let (m, r) = (model.to_str().unwrap(), raw.to_str().unwrap());
        let bake = ok_json(&[
            "bake",
            &data(scene),
            "--res",
            "32",
            "--cube",
            "8",
            "-o",
            m,
            "--raw",
            r,
            "--json",
            "--quiet",
        ]);
        let reported = bake["image_error"]["worst"].as_f64().unwrap();
        assert!(reported <= 0.05, "{name}: bake's image error {reported}");
        // The bake's own probe seed (render::probes::DEFAULT_SEED), then a fresh one.
        for (seed, bound) in [("1592598535", 0.055), ("99", 0.15)] {
            let out = ok_json(&[
                "render",
                m,
                "--cpu",
                "--reference",
                r,
                "--probe-seed",
                seed,
                "-o",
                png.to_str().unwrap(),
                "--json",
            ]);
            let worst = out["probe_error"]["worst"].as_f64().unwrap();
            assert!(
                worst <= bound,
                "{name}, probe seed {seed}: worst {worst} > {bound}"
            );
        }
    }
}
