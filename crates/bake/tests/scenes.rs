//! Every scene in the repository's `assets/scenes` (and the built-in one) loads and bakes.

use std::path::{Path, PathBuf};

use bake::{BakeSettings, Baker, Scene, default_scene, load_scene};

fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scenes")
}

fn small() -> BakeSettings {
    BakeSettings {
        width: 32,
        height: 32,
        cube: 4,
        ..BakeSettings::default()
    }
}

fn bake_all_rows(scene: &Scene, settings: &BakeSettings) -> anyhow::Result<(Baker, Vec<f32>)> {
    let baker = Baker::new(scene, settings)?;
    let l = baker.cubemap().lights();
    let pixels: Vec<u32> = (0..settings.width * settings.height).collect();
    let mut out = vec![0.0f32; pixels.len() * l];
    baker.rows(&pixels, &mut out)?;
    Ok((baker, out))
}

fn check_rows(name: &str, baker: &Baker, rows: &[f32]) {
    let l = baker.cubemap().lights();
    let g = baker.gbuffer();
    assert!(rows.iter().all(|v| v.is_finite() && *v >= 0.0), "{name}");
    let covered = g.mask.iter().filter(|&&m| m == 1).count();
    assert!(covered > 0, "{name}: no pixel sees the scene");
    for (p, row) in rows.chunks(l).enumerate() {
        if g.mask[p] == 0 {
            assert!(row.iter().all(|&v| v == 0.0), "{name}: pixel {p}");
        }
    }
    // Some light reaches the visible points (the scenes are not closed boxes).
    let total: f32 = rows.iter().sum();
    assert!(total > 0.0, "{name}: all rows are zero");
}

#[test]
fn every_shared_scene_bakes() -> anyhow::Result<()> {
    let dir = scenes_dir();
    let files = [
        "AnimatedMorphSphere.glb",
        "CornellBox.glb",
        "MetalRoughSpheresNoTextures.glb",
        "TransmissionTest.glb",
        "Suzanne/Suzanne.gltf",
        "MixedLightingExample/MixedLightingExample.gltf",
    ];
    for f in files {
        let t = std::time::Instant::now();
        let scene = load_scene(&dir.join(f))?;
        let (baker, rows) = bake_all_rows(&scene, &small())?;
        println!(
            "{f}: {} tris, {} warnings, {:.2}s\n{}",
            scene.triangle_count(),
            scene.warnings().len(),
            t.elapsed().as_secs_f64(),
            baker.plan()
        );
        check_rows(f, &baker, &rows);
    }
    Ok(())
}

#[test]
fn default_scene_bakes_with_shadows_and_gloss() -> anyhow::Result<()> {
    let scene = default_scene();
    let settings = BakeSettings { cube: 8, ..small() };
    let (baker, rows) = bake_all_rows(&scene, &settings)?;
    println!("{}", baker.plan());
    check_rows("default", &baker, &rows);
    let plan = baker.plan();
    assert!(plan.shadows.on && !plan.shadows.forced);
    assert!(plan.glossy.on && !plan.glossy.forced);
    assert!(!plan.interreflection.on, "{}", plan.interreflection.reason);
    Ok(())
}
