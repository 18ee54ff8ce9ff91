//! The effect plan on real scenes: what is simulated, what is skipped, and the counters that
//! prove it.

mod common;

use std::path::{Path, PathBuf};

use bake::{BakeSettings, Baker, Bounces, Toggle, load_scene};
use common::all_rows;

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name)
}

fn small() -> BakeSettings {
    BakeSettings {
        width: 24,
        height: 24,
        cube: 8,
        ..BakeSettings::default()
    }
}

#[test]
fn lone_convex_sphere_bakes_with_zero_shadow_rays() -> anyhow::Result<()> {
    let scene = load_scene(&scene_path("AnimatedMorphSphere.glb"))?;
    let baker = Baker::new(&scene, &small())?;
    println!("{}", baker.plan());
    assert!(!baker.plan().shadows.on && !baker.plan().shadows.forced);
    assert!(!baker.plan().interreflection.on);
    let rows = all_rows(&baker);
    assert!(rows.iter().any(|&v| v > 0.0));
    let report = baker.effect_report();
    assert_eq!(report[0].name, "shadows");
    assert_eq!(report[0].rays, 0, "{}", report[0].reason);
    assert_eq!(report[2].rays, 0);
    // The counter counts: forcing shadows traces rays for the same pixels.
    let forced = Baker::new(
        &scene,
        &BakeSettings {
            shadows: Toggle::On,
            ..small()
        },
    )?;
    let _ = all_rows(&forced);
    assert!(forced.effect_report()[0].rays > 0);
    Ok(())
}

#[test]
fn forcing_overrides_the_plan_and_reports_costs() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let settings = BakeSettings {
        width: 8,
        height: 8,
        cube: 4,
        shadows: Toggle::Off,
        glossy: Toggle::On,
        bounces: Bounces::Fixed(1),
        ..BakeSettings::default()
    };
    let baker = Baker::new(&scene, &settings)?;
    let plan = baker.plan();
    assert!(!plan.shadows.on && plan.shadows.forced);
    assert!(plan.glossy.on && plan.glossy.forced);
    assert!(plan.interreflection.on && plan.bounces == 1);
    let _ = all_rows(&baker);
    let report = baker.effect_report();
    assert_eq!(report[0].rays, 0);
    assert!(report[2].rays > 0 && report[2].seconds > 0.0);
    assert!(report[1].seconds > 0.0 && baker.phong_evaluations() > 0);
    // Serialisable for --json, with the docs/design.md §9 keys.
    let json = serde_json::to_value(&report)?;
    for key in ["name", "on", "reason", "seconds", "rays"] {
        assert!(json[0].get(key).is_some(), "missing {key}");
    }
    let plan_json = serde_json::to_value(baker.plan())?;
    assert_eq!(plan_json["interreflection"]["on"], true);
    Ok(())
}

#[test]
fn rows_are_thread_safe_and_independent_of_tiling() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let settings = BakeSettings {
        width: 16,
        height: 16,
        cube: 4,
        texel_samples: 4,
        camera_samples: 2,
        ..BakeSettings::default()
    };
    let baker = Baker::new(&scene, &settings)?;
    let whole = all_rows(&baker);
    let l = baker.cubemap().lights();
    // Two threads ask for interleaved pixel sets at once.
    let (even, odd): (Vec<u32>, Vec<u32>) = (0..256u32).partition(|p| p % 2 == 0);
    let (a, b) = std::thread::scope(|s| {
        let ha = s.spawn(|| {
            let mut out = vec![0.0; even.len() * l];
            baker.rows(&even, &mut out).map(|_| out)
        });
        let hb = s.spawn(|| {
            let mut out = vec![0.0; odd.len() * l];
            baker.rows(&odd, &mut out).map(|_| out)
        });
        (ha.join(), hb.join())
    });
    let (a, b) = (a.expect("thread")?, b.expect("thread")?);
    for (k, &p) in even.iter().enumerate() {
        assert_eq!(
            &a[k * l..(k + 1) * l],
            &whole[p as usize * l..(p as usize + 1) * l]
        );
    }
    for (k, &p) in odd.iter().enumerate() {
        assert_eq!(
            &b[k * l..(k + 1) * l],
            &whole[p as usize * l..(p as usize + 1) * l]
        );
    }
    Ok(())
}

#[test]
fn baker_can_be_shared_between_threads() {
    fn shared<T: Send + Sync>() {}
    shared::<Baker>();
    shared::<bake::Scene>();
}

#[test]
fn closed_box_calls_for_interreflection_and_it_adds_light() -> anyhow::Result<()> {
    let scene = load_scene(&scene_path("CornellBox.glb"))?;
    let baker = Baker::new(&scene, &small())?;
    println!("{}", baker.plan());
    assert!(baker.plan().shadows.on);
    assert!(baker.plan().interreflection.on && !baker.plan().interreflection.forced);
    let with = all_rows(&baker);
    let direct = Baker::new(
        &scene,
        &BakeSettings {
            bounces: Bounces::Fixed(0),
            ..small()
        },
    )?;
    let without = all_rows(&direct);
    let (a, b): (f64, f64) = (
        with.iter().map(|&v| v as f64).sum(),
        without.iter().map(|&v| v as f64).sum(),
    );
    let l = baker.cubemap().lights();
    let mut ratios: Vec<(f64, f64)> = with
        .chunks(l)
        .zip(without.chunks(l))
        .map(|(w, d)| (w.iter().sum::<f32>() as f64, d.iter().sum::<f32>() as f64))
        .filter(|r| r.1 > 0.0)
        .collect();
    ratios.sort_by(|a, b| (a.0 / a.1).total_cmp(&(b.0 / b.1)));
    let top = ratios.last().map(|r| r.0 / r.1).unwrap_or(0.0);
    println!("total gain {:.3}, largest pixel gain {top:.3}", a / b);
    // Outer faces see only the sky (no gain); inside the box pixels gain tens of percent.
    assert!(
        ratios[0].0 / ratios[0].1 < 1.0 + 1e-6 && top > 1.3,
        "largest gain {top}"
    );
    // Every entry gains (indirect light is non-negative) and the total gains visibly.
    assert!(with.iter().zip(&without).all(|(w, d)| w >= d));
    assert!(a > 1.05 * b, "with bounces {a}, direct only {b}");
    Ok(())
}
