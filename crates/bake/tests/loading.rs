//! glTF loading details: node transforms, cameras and overrides, required extensions.

use std::path::{Path, PathBuf};

use bake::{BakeSettings, Baker, CameraOverride, load_scene};
use glam::Vec3;

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name)
}

#[test]
fn node_scale_applies_and_framing_is_automatic() -> anyhow::Result<()> {
    // The sphere has radius 1 after its node's ×100 scale.
    let scene = load_scene(&scene_path("AnimatedMorphSphere.glb"))?;
    let (lo, hi) = scene.bounds().ok_or_else(|| anyhow::anyhow!("empty"))?;
    let size = hi - lo;
    assert!(
        (size.max_element() - 2.0).abs() < 0.05,
        "bounds {lo} .. {hi}"
    );
    assert!(scene.camera().is_none());
    let baker = Baker::new(
        &scene,
        &BakeSettings {
            width: 8,
            height: 8,
            cube: 2,
            ..BakeSettings::default()
        },
    )?;
    let cam = baker.camera();
    assert!((cam.target - 0.5 * (lo + hi)).length() < 1e-5);
    // The framing keeps the whole bounding sphere in view: the corners miss the sphere.
    let g = baker.gbuffer();
    assert_eq!(g.mask[0], 0);
    assert_eq!(g.mask[(3 * 8 + 4) as usize], 1);
    Ok(())
}

#[test]
fn scene_camera_is_used_and_overrides_replace_fields() -> anyhow::Result<()> {
    let scene = load_scene(&scene_path("TransmissionTest.glb"))?;
    let own = *scene
        .camera()
        .ok_or_else(|| anyhow::anyhow!("TransmissionTest has a camera node"))?;
    let small = BakeSettings {
        width: 8,
        height: 8,
        cube: 2,
        ..BakeSettings::default()
    };
    let baker = Baker::new(&scene, &small)?;
    assert_eq!(*baker.camera(), own);
    let eye = own.eye + Vec3::new(0.0, 0.5, 0.0);
    let moved = Baker::new(
        &scene,
        &BakeSettings {
            camera: CameraOverride {
                eye: Some(eye),
                fov_deg: Some(20.0),
                ..CameraOverride::default()
            },
            ..small
        },
    )?;
    let c = moved.camera();
    assert_eq!(
        (c.eye, c.target, c.up, c.fov_deg),
        (eye, own.target, own.up, 20.0)
    );
    Ok(())
}

#[test]
fn required_extensions_do_not_stop_a_bake() -> anyhow::Result<()> {
    // extensionsRequired = KHR_texture_transform, KHR_lights_punctual.
    let scene = load_scene(&scene_path(
        "MixedLightingExample/MixedLightingExample.gltf",
    ))?;
    assert!(
        scene
            .warnings()
            .iter()
            .any(|w| w.contains("KHR_lights_punctual")),
        "{:?}",
        scene.warnings()
    );
    assert!(!scene.textures().is_empty());
    Ok(())
}
