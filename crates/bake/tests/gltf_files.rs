//! What a glTF's URIs may make the loader read: regular files only, inside the scene's folder
//! unless allowed, never more than a buffer's `byteLength`, never a FIFO or a device; and the
//! messages for glTF 1.0 and for triangles whose area is beyond f32.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bake::{BakeError, LoadOptions, Scene, load_scene, load_scene_with};

const OPEN: LoadOptions = LoadOptions {
    allow_outside_paths: true,
};

/// 36 bytes: one triangle at `scale`.
fn triangle_bytes(scale: f32) -> Vec<u8> {
    [[0.0, 0.0, 0.0], [scale, 0.0, 0.0], [0.0, scale, 0.0f32]]
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// A one-triangle glTF whose buffer is `uri` with `byte_length`, and optionally a base-colour
/// texture at `image_uri`.
fn gltf(uri: &str, byte_length: u64, image_uri: Option<&str>) -> String {
    let texture = match image_uri {
        Some(u) => format!(
            r#","materials":[{{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0}}}}}}],
            "textures":[{{"source":0}}],"images":[{{"uri":{u:?}}}]"#
        ),
        None => String::new(),
    };
    let material = if image_uri.is_some() {
        r#","material":0"#
    } else {
        ""
    };
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
        "nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}{material}}}]}}],
        "buffers":[{{"byteLength":{byte_length},"uri":{uri:?}}}],
        "bufferViews":[{{"buffer":0,"byteLength":36}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3",
        "min":[0,0,0],"max":[1,1,0]}}]{texture}}}"#
    )
}

/// A scene folder `scene/` inside a temporary folder, with `tri.bin` in it and `outside.bin`
/// beside it.
fn folder() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    std::fs::create_dir(&scene).unwrap();
    std::fs::write(scene.join("tri.bin"), triangle_bytes(1.0)).unwrap();
    std::fs::write(dir.path().join("outside.bin"), triangle_bytes(1.0)).unwrap();
    (dir, scene)
}

fn write(scene_dir: &Path, json: &str) -> PathBuf {
    let p = scene_dir.join("s.gltf");
    std::fs::write(&p, json).unwrap();
    p
}

/// Loads on another thread and fails the test if that takes more than 20 s (a FIFO once
/// blocked forever).
fn load(p: &Path, options: LoadOptions) -> Result<Scene, BakeError> {
    let (tx, rx) = mpsc::channel();
    let p = p.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(load_scene_with(&p, options));
    });
    rx.recv_timeout(Duration::from_secs(20))
        .expect("the loader returned within 20 s")
}

fn error(p: &Path, options: LoadOptions) -> String {
    match load(p, options) {
        Ok(_) => panic!("{} loaded", p.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn buffers_inside_the_folder_load() {
    let (_dir, scene) = folder();
    let p = write(&scene, &gltf("tri.bin", 36, None));
    assert_eq!(
        load(&p, LoadOptions::default()).unwrap().triangle_count(),
        1
    );
    std::fs::write(scene.join("a b.bin"), triangle_bytes(1.0)).unwrap();
    let p = write(&scene, &gltf("a%20b.bin", 36, None));
    assert_eq!(load_scene(&p).unwrap().triangle_count(), 1);
}

#[test]
fn paths_outside_the_folder_need_the_flag() {
    let (dir, scene) = folder();
    let outside = dir.path().join("outside.bin");
    for uri in [
        "../outside.bin".to_string(),
        outside.display().to_string(),
        format!("file://{}", outside.display()),
        "../../../../../../../../dev/urandom".to_string(),
    ] {
        let p = write(&scene, &gltf(&uri, 36, None));
        let e = error(&p, LoadOptions::default());
        assert!(e.contains("outside the scene's folder"), "{uri}: {e}");
        assert!(e.contains("--allow-outside-paths"), "{uri}: {e}");
    }
    let p = write(&scene, &gltf("../outside.bin", 36, None));
    assert_eq!(load(&p, OPEN).unwrap().triangle_count(), 1);
    // A symbolic link inside the folder that leads out of it is outside too.
    std::os::unix::fs::symlink(&outside, scene.join("link.bin")).unwrap();
    let p = write(&scene, &gltf("link.bin", 36, None));
    assert!(error(&p, LoadOptions::default()).contains("outside"));
    assert_eq!(load(&p, OPEN).unwrap().triangle_count(), 1);
}

#[test]
fn devices_and_fifos_are_refused_without_reading() {
    let (dir, scene) = folder();
    std::os::unix::fs::symlink("/dev/zero", scene.join("zero.bin")).unwrap();
    for (uri, options) in [
        ("/dev/zero", OPEN),
        ("zero.bin", OPEN),
        ("file:///dev/urandom", OPEN),
    ] {
        let p = write(&scene, &gltf(uri, 36, None));
        let t = Instant::now();
        let e = error(&p, options);
        assert!(
            e.contains("character device, not a regular file"),
            "{uri}: {e}"
        );
        assert!(t.elapsed() < Duration::from_secs(5));
    }
    let fifo = scene.join("pipe.bin");
    let ok = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(ok.success());
    let p = write(&scene, &gltf("pipe.bin", 36, None));
    let e = error(&p, LoadOptions::default());
    assert!(e.contains("named pipe (FIFO)"), "{e}");
    // The scene file itself.
    let e = error(&fifo, OPEN);
    assert!(e.contains("named pipe (FIFO)"), "{e}");
    let e = error(Path::new("/dev/zero"), OPEN);
    assert!(e.contains("character device"), "{e}");
    let e = error(dir.path(), OPEN);
    assert!(e.contains("a folder"), "{e}");
}

/// A buffer is read up to its `byteLength`, however large the file behind it (a sparse 4 GiB
/// file here), and a `byteLength` beyond the cap or the file is refused.
#[test]
fn buffers_are_read_to_their_byte_length_only() {
    let (_dir, scene) = folder();
    let big = scene.join("big.bin");
    std::fs::write(&big, triangle_bytes(1.0)).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&big)
        .unwrap()
        .set_len(4 << 30)
        .unwrap();
    let p = write(&scene, &gltf("big.bin", 72, None));
    let t = Instant::now();
    assert_eq!(
        load(&p, LoadOptions::default()).unwrap().triangle_count(),
        1
    );
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    let p = write(&scene, &gltf("big.bin", 3 << 30, None));
    let e = error(&p, LoadOptions::default());
    assert!(e.contains("more than the 2 GiB"), "{e}");
    let p = write(&scene, &gltf("tri.bin", 40, None));
    let e = error(&p, LoadOptions::default());
    assert!(e.contains("has 36 bytes, fewer than the 40"), "{e}");
}

#[test]
fn malformed_uris_are_errors() {
    let (_dir, scene) = folder();
    for (uri, expected) in [
        ("%FF.bin", "not UTF-8"),
        ("%2.bin", "percent escape"),
        ("http://example.com/x.bin", "\"http\" is not supported"),
        ("nothere.bin", "nothere.bin"),
    ] {
        let p = write(&scene, &gltf(uri, 36, None));
        let e = error(&p, LoadOptions::default());
        assert!(e.contains(expected), "{uri}: {e}");
    }
}

/// An image URI that may not be read leaves the material's factor, with a warning that says
/// why, and is never read.
#[test]
fn image_uris_are_held_to_the_same_rules() {
    let (_dir, scene) = folder();
    for (uri, why) in [
        ("/dev/zero", "outside the scene's folder"),
        ("../outside.bin", "outside the scene's folder"),
        ("missing.png", "missing.png"),
    ] {
        let p = write(&scene, &gltf("tri.bin", 36, Some(uri)));
        let s = load(&p, LoadOptions::default()).unwrap();
        assert!(
            s.warnings().iter().any(|w| w.contains(why)),
            "{uri}: {:?}",
            s.warnings()
        );
    }
    let p = write(&scene, &gltf("tri.bin", 36, Some("/dev/zero")));
    let s = load(&p, OPEN).unwrap();
    assert!(
        s.warnings().iter().any(|w| w.contains("character device")),
        "{:?}",
        s.warnings()
    );
}

#[test]
fn gltf_1_is_named() {
    let (_dir, scene) = folder();
    let p = write(
        &scene,
        r#"{"asset":{"version":"1.0"},"meshes":{"m":{"primitives":[]}},"scene":"s",
        "scenes":{"s":{"nodes":[]}}}"#,
    );
    let e = error(&p, LoadOptions::default());
    assert!(e.contains("glTF 1.0") && e.contains("only glTF 2.0"), "{e}");
    let glb = scene.join("old.glb");
    let mut bytes = b"glTF".to_vec();
    bytes.extend_from_slice(&1u32.to_le_bytes());
    bytes.extend_from_slice(&20u32.to_le_bytes());
    bytes.extend_from_slice(&[0; 8]);
    std::fs::write(&glb, bytes).unwrap();
    let e = error(&glb, LoadOptions::default());
    assert!(e.contains("glTF 1.0 (binary)"), "{e}");
}

/// Triangles at ±1e38 or 1e-20 scale are not degenerate: their area is beyond f32, and the
/// message says so.
#[test]
fn huge_and_tiny_triangles_are_named_for_their_scale() {
    let (_dir, scene) = folder();
    for (scale, expected) in [(1e38f32, "overflows f32"), (1e-20, "underflows f32")] {
        std::fs::write(scene.join("s.bin"), triangle_bytes(scale)).unwrap();
        let p = write(&scene, &gltf("s.bin", 36, None));
        let e = error(&p, LoadOptions::default());
        assert!(
            e.contains(expected) && !e.contains("degenerate"),
            "{scale}: {e}"
        );
    }
}
