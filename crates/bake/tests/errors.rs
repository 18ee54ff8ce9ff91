//! Bad input gives a clear error, never a panic.

use std::path::PathBuf;

use bake::{BakeError, BakeSettings, Baker, Material, MeshData, Scene, load_scene};
use glam::{Mat4, Vec3};

fn temp_file(name: &str, contents: &[u8]) -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("bake-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let p = dir.join(name);
    std::fs::write(&p, contents)?;
    Ok(p)
}

fn base64(bytes: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A one-triangle glTF with positions `p` embedded as a data URI.
fn triangle_gltf(p: [[f32; 3]; 3]) -> String {
    let bytes: Vec<u8> = p.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
        "nodes":[{{"mesh":0}}],"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
        "buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{}"}}],
        "bufferViews":[{{"buffer":0,"byteLength":36}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3",
        "min":[0,0,0],"max":[1,1,0]}}]}}"#,
        base64(&bytes)
    )
}

#[test]
fn missing_file() {
    let e = load_scene(std::path::Path::new("/nonexistent/scene.glb"));
    assert!(matches!(e, Err(BakeError::Io { .. })), "{e:?}");
}

#[test]
fn not_gltf() -> anyhow::Result<()> {
    let p = temp_file("garbage.gltf", b"{ this is not json")?;
    assert!(matches!(load_scene(&p), Err(BakeError::Gltf { .. })));
    Ok(())
}

#[test]
fn missing_buffer_names_the_file() -> anyhow::Result<()> {
    let json = triangle_gltf([[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).replace(
        r#""uri":"data:application/octet-stream;base64,"#,
        r#""uri":"nothere.bin","unused":""#,
    );
    let p = temp_file("missing_buffer.gltf", json.as_bytes())?;
    match load_scene(&p) {
        Err(e @ BakeError::MissingBuffer { .. }) => {
            assert!(e.to_string().contains("nothere.bin"), "{e}")
        }
        other => panic!("expected MissingBuffer, got {other:?}"),
    }
    Ok(())
}

#[test]
fn embedded_triangle_loads() -> anyhow::Result<()> {
    let p = temp_file(
        "ok.gltf",
        triangle_gltf([[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).as_bytes(),
    )?;
    let scene = load_scene(&p)?;
    assert_eq!(scene.triangle_count(), 1);
    Ok(())
}

#[test]
fn no_triangles() -> anyhow::Result<()> {
    let json = r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{}]}"#;
    let p = temp_file("empty.gltf", json.as_bytes())?;
    assert!(matches!(load_scene(&p), Err(BakeError::NoTriangles { .. })));
    // An empty hand-made scene cannot be baked either.
    let e = Baker::new(&Scene::new(), &BakeSettings::default());
    assert!(matches!(e, Err(BakeError::NoTriangles { .. })));
    Ok(())
}

#[test]
fn nan_vertex() -> anyhow::Result<()> {
    let p = temp_file(
        "nan.gltf",
        triangle_gltf([[0.0; 3], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]]).as_bytes(),
    )?;
    match load_scene(&p) {
        Err(e @ BakeError::NonFiniteVertex { .. }) => assert!(e.to_string().contains("vertex 1")),
        other => panic!("expected NonFiniteVertex, got {other:?}"),
    }
    Ok(())
}

#[test]
fn degenerate_triangles_are_skipped_and_counted() -> anyhow::Result<()> {
    let mut scene = Scene::new();
    let m = scene.add_material(Material::default());
    let pos = [
        Vec3::ZERO,
        Vec3::X,
        Vec3::Y,
        Vec3::new(2.0, 0.0, 0.0),
        Vec3::new(3.0, 0.0, 0.0),
    ];
    let idx = [0, 1, 2, 0, 3, 4, 1, 1, 2];
    let added = scene.add_mesh(
        &MeshData {
            name: "mixed",
            positions: &pos,
            normals: None,
            uvs: None,
            indices: Some(&idx),
            material: m,
        },
        Mat4::IDENTITY,
    )?;
    assert_eq!((added, scene.skipped_degenerate()), (1, 2));
    // Out-of-range indices are an error, not a panic.
    let bad = scene.add_mesh(
        &MeshData {
            name: "bad",
            positions: &pos,
            normals: None,
            uvs: None,
            indices: Some(&[0, 1, 9]),
            material: m,
        },
        Mat4::IDENTITY,
    );
    assert!(matches!(bad, Err(BakeError::BadIndex { index: 9, .. })));
    // A degenerate-only glTF is "no triangles".
    let p = temp_file(
        "degenerate.gltf",
        triangle_gltf([[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]).as_bytes(),
    )?;
    match load_scene(&p) {
        Err(e @ BakeError::NoTriangles { .. }) => assert!(e.to_string().contains("1 degenerate")),
        other => panic!("expected NoTriangles, got {other:?}"),
    }
    Ok(())
}

#[test]
fn impossible_sizes() {
    let scene = bake::default_scene();
    let with = |w: u32, h: u32, cube: usize| {
        Baker::new(
            &scene,
            &BakeSettings {
                width: w,
                height: h,
                cube,
                ..BakeSettings::default()
            },
        )
    };
    assert!(matches!(with(0, 16, 4), Err(BakeError::InvalidSetting(_))));
    assert!(matches!(with(16, 16, 0), Err(BakeError::InvalidSetting(_))));
    match with(1 << 20, 1 << 20, 32) {
        Err(e @ BakeError::TooLarge { .. }) => assert!(e.to_string().contains("GiB"), "{e}"),
        other => panic!("expected TooLarge, got {:?}", other.err()),
    }
    assert!(matches!(
        with(16, 16, 1 << 20),
        Err(BakeError::TooLarge { .. })
    ));
    let settings = BakeSettings {
        texel_samples: 0,
        ..BakeSettings::default()
    };
    assert!(matches!(
        Baker::new(&scene, &settings),
        Err(BakeError::InvalidSetting(_))
    ));
}

#[test]
fn rows_check_their_arguments() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let settings = BakeSettings {
        width: 4,
        height: 4,
        cube: 2,
        ..BakeSettings::default()
    };
    let baker = Baker::new(&scene, &settings)?;
    let mut out = vec![0.0; 24];
    assert!(matches!(
        baker.rows(&[16], &mut out),
        Err(BakeError::PixelOutOfRange { pixel: 16, .. })
    ));
    assert!(matches!(
        baker.rows(&[0, 1], &mut out),
        Err(BakeError::OutputSize {
            expected: 48,
            actual: 24
        })
    ));
    Ok(())
}

/// Accessors the `gltf` reader would assert on, hit `unreachable!` with, or misread in release
/// builds are refused with an error naming the accessor (one of them is
/// `fuzz/regressions/gltf_scene/gltf_position_vec4.gltf`).
#[test]
fn malformed_accessors_are_errors_not_panics() -> anyhow::Result<()> {
    let ok = triangle_gltf([[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let cases: [(&str, String, &str); 7] = [
        (
            "vec4_positions",
            ok.replace(r#""type":"VEC3""#, r#""type":"VEC4""#),
            "POSITION",
        ),
        (
            "u16_positions",
            ok.replace(r#""componentType":5126"#, r#""componentType":5123"#),
            "POSITION",
        ),
        (
            "short_stride",
            ok.replace(r#""byteLength":36}]"#, r#""byteLength":36,"byteStride":8}]"#),
            "stride",
        ),
        (
            "past_the_view",
            ok.replace(r#""count":3"#, r#""count":4"#),
            "ends at byte",
        ),
        (
            "sparse",
            ok.replace(
                r#""count":3,"#,
                r#""count":3,"sparse":{"count":1,"indices":{"bufferView":0,"componentType":5121},"values":{"bufferView":0}},"#,
            ),
            "sparse",
        ),
        (
            "float_indices",
            ok.replace(
                r#""attributes":{"POSITION":0}"#,
                r#""attributes":{"POSITION":0},"indices":1"#,
            )
            .replace(
                r#""max":[1,1,0]}]"#,
                r#""max":[1,1,0]},{"bufferView":0,"componentType":5126,"count":3,"type":"SCALAR"}]"#,
            ),
            "indices",
        ),
        (
            "no_elements",
            ok.replace(r#""count":3"#, r#""count":0"#),
            "",
        ),
    ];
    for (name, json, fragment) in cases {
        assert_ne!(json, ok, "{name}: the replacement did not apply");
        let p = temp_file(&format!("{name}.gltf"), json.as_bytes())?;
        match load_scene(&p) {
            Err(e @ BakeError::Gltf { .. }) => {
                let msg = e.to_string();
                eprintln!("{name}: {msg}");
                assert!(msg.contains(fragment), "{name}: {msg}");
            }
            other => panic!("{name}: expected a glTF error, got {other:?}"),
        }
    }
    // A GLB header whose declared length is shorter than the header itself, or longer than
    // the file.
    for (name, declared) in [("short", 4u32), ("long", 4096)] {
        let mut glb = b"glTF".to_vec();
        glb.extend(2u32.to_le_bytes());
        glb.extend(declared.to_le_bytes());
        glb.extend(b"0000JSON{}");
        let p = temp_file(&format!("{name}.glb"), &glb)?;
        match load_scene(&p) {
            Err(e @ BakeError::Gltf { .. }) => {
                assert!(e.to_string().contains("GLB header declares"), "{e}")
            }
            other => panic!("{name}: expected a glTF error, got {other:?}"),
        }
    }
    let fuzzed = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/regressions/gltf_scene/gltf_position_vec4.gltf");
    assert!(matches!(load_scene(&fuzzed), Err(BakeError::Gltf { .. })));
    let fuzzed = fuzzed.with_file_name("glb_length_below_header.glb");
    assert!(matches!(load_scene(&fuzzed), Err(BakeError::Gltf { .. })));
    // POSITION pointing at an accessor that does not exist (gltf-json's validation panicked).
    let dangling = ok.replace(r#"{"POSITION":0}"#, r#"{"POSITION":7}"#);
    let p = temp_file("dangling.gltf", dangling.as_bytes())?;
    match load_scene(&p) {
        Err(e @ BakeError::Gltf { .. }) => assert!(e.to_string().contains("accessor 7"), "{e}"),
        other => panic!("dangling accessor: expected a glTF error, got {other:?}"),
    }
    let fuzzed = fuzzed.with_file_name("position_accessor_missing.glb");
    assert!(matches!(load_scene(&fuzzed), Err(BakeError::Gltf { .. })));
    Ok(())
}
