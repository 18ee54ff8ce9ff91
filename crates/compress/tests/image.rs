//! The `image-adaptive` method against the exact transport: the image error it reports is the
//! error of the relit image, under its probes and under lights it never saw, and a hard shadow
//! keeps its edge.

use compress::accuracy::{ProbeSet, model_image};
use compress::probe_reference::{ProbeReference, model_images, probe_errors};
use compress::{CompressSettings, DenseSource, Method, Model, compress_image};

const SIDE: usize = 32;
const LIGHTS: usize = 96;

/// Where light `j`'s shadow edge lies: pixels left of it are in shadow. Like a blocker's
/// shadow under a turning sun, it moves smoothly with the light.
fn edge(j: usize) -> usize {
    j * SIDE / LIGHTS
}

/// A plane with one hard shadow edge per light, a soft shading gradient and, for every third
/// light, a glossy highlight; a round hole of pixels that see the environment.
fn scene() -> DenseSource {
    let mut t = vec![0.0f32; SIDE * SIDE * LIGHTS];
    let mut mask = vec![true; SIDE * SIDE];
    for y in 0..SIDE {
        for x in 0..SIDE {
            let p = y * SIDE + x;
            let (dx, dy) = (x as f64 - 24.0, y as f64 - 8.0);
            if dx * dx + dy * dy < 9.0 {
                mask[p] = false;
                continue;
            }
            for j in 0..LIGHTS {
                if x < edge(j) {
                    continue;
                }
                let shade = 0.01 * (1.0 + (j % 5) as f64) * (1.0 + 0.5 * (0.3 * y as f64).sin());
                let gloss = if j % 3 == 0 {
                    let (cx, cy) = (
                        (j * SIDE / LIGHTS) as f64,
                        16.0 + 8.0 * (j as f64 / 15.0).sin(),
                    );
                    0.2 * (-((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)) / 6.0).exp()
                } else {
                    0.0
                };
                t[p * LIGHTS + j] = (shade + gloss) as f32;
            }
        }
    }
    DenseSource {
        width: SIDE,
        height: SIDE,
        lights: LIGHTS,
        t,
        mask,
    }
}

/// Suns at the given lights (one texel each) and a uniform sky.
fn probes(suns: impl Iterator<Item = usize>) -> ProbeSet {
    let (mut names, mut radiance) = (Vec::new(), Vec::new());
    for j in suns {
        names.push(format!("sun {j}"));
        radiance.extend((0..LIGHTS).map(|i| if i == j { 1.0 } else { 0.0 }));
    }
    names.push("sky".into());
    radiance.extend(std::iter::repeat_n(1.0, LIGHTS));
    ProbeSet::new(LIGHTS, names, radiance).expect("valid probes")
}

fn settings(tolerance: f64) -> CompressSettings {
    CompressSettings {
        tolerance,
        method: Method::ImageAdaptive,
        tile: 16,
        ..CompressSettings::default()
    }
}

fn bake(tolerance: f64) -> (DenseSource, ProbeSet, Model) {
    let source = scene();
    let set = probes((0..LIGHTS).step_by(2));
    let (model, report) =
        compress_image(&source, &settings(tolerance), &set, &|_| {}).expect("compresses");
    assert_eq!(report.image_error, model.accuracy);
    (source, set, model)
}

#[test]
fn reported_image_error_is_the_measured_one_and_within_tolerance() {
    let eps = 0.05;
    let (source, set, model) = bake(eps);
    let reported = model.accuracy.clone().expect("accuracy stored");
    let measured = probe_errors(&model, &source, &set).expect("measures");
    // Every pixel is in the floor sample here, so the two floors agree; what is left is the
    // f32 storage of U and W.
    assert!(reported.worst <= eps, "reported {reported:?}");
    assert!(
        (measured.worst - reported.worst).abs() <= 1e-3 * eps,
        "measured {} reported {}",
        measured.worst,
        reported.worst
    );
    let dense = model.n_global as f64;
    assert!(
        model.cost_per_pixel() < dense,
        "cost {} per pixel is not below the dense {dense}",
        model.cost_per_pixel()
    );
}

#[test]
fn lights_outside_the_probe_set_stay_near_the_tolerance() {
    let eps = 0.05;
    let (source, _, model) = bake(eps);
    // The suns the probe set skipped: the bound is not tuned to its own probes. It carries to
    // a light between two probe suns when the probes sample the directions as finely as the
    // shadows move (here one probe per 2/3 px of edge travel; with one per 4/3 px a fresh sun
    // errs by 0.55). The margin, 1.5 ε, is what such a light may add.
    let fresh = probes((0..LIGHTS).filter(|j| j % 2 != 0));
    let measured = probe_errors(&model, &source, &fresh).expect("measures");
    assert!(
        measured.worst <= 1.5 * eps,
        "worst {} under {}",
        measured.worst,
        fresh.names[measured.worst_probe]
    );
}

#[test]
fn a_hard_shadow_keeps_its_edge_and_contrast() {
    let (source, _, model) = bake(0.05);
    let j = 72; // a probe sun with its edge at x = 24, away from the hole's rows below
    let mut sun = vec![0.0f32; LIGHTS];
    sun[j] = 1.0;
    let img = model_image(&model, &sun);
    for y in 16..SIDE {
        let exact = |x: usize| source.t[(y * SIDE + x) * LIGHTS + j] as f64;
        let lit = (edge(j)..SIDE).map(exact).sum::<f64>() / (SIDE - edge(j)) as f64;
        let first = (0..SIDE).find(|&x| img[y * SIDE + x] >= 0.5 * lit);
        assert_eq!(first, Some(edge(j)), "row {y}: edge moved");
        let got = (edge(j)..SIDE).map(|x| img[y * SIDE + x]).sum::<f64>() / (SIDE - edge(j)) as f64;
        let dark = (0..edge(j))
            .map(|x| img[y * SIDE + x].abs())
            .fold(0.0, f64::max);
        assert!(
            (got - lit).abs() <= 0.05 * lit,
            "row {y}: lit side {got} vs {lit}"
        );
        assert!(
            dark <= 0.05 * lit,
            "row {y}: shadow side reaches {dark} of {lit}"
        );
    }
}

#[test]
fn a_tighter_tolerance_costs_more_and_errs_less() {
    let (_, _, loose) = bake(0.1);
    let (_, _, tight) = bake(0.02);
    let (l, t) = (
        loose.accuracy.clone().unwrap(),
        tight.accuracy.clone().unwrap(),
    );
    assert!(t.worst <= 0.02 && l.worst <= 0.1, "{l:?} {t:?}");
    assert!(tight.cost_per_pixel() > loose.cost_per_pixel());
}

#[test]
fn bad_tolerances_and_probe_sets_are_refused() {
    let source = scene();
    let set = probes(0..4);
    for eps in [0.0, 1.0, -0.1, f64::NAN, 2.0] {
        let e = compress_image(&source, &settings(eps), &set, &|_| {}).unwrap_err();
        assert!(e.to_string().contains("tolerance"), "{eps}: {e}");
    }
    let other = ProbeSet::new(6, vec!["sky".into()], vec![1.0; 6]).unwrap();
    let e = compress_image(&source, &settings(0.05), &other, &|_| {}).unwrap_err();
    assert!(e.to_string().contains("probe set"), "{e}");
}

#[test]
fn the_model_file_keeps_the_lit_lights_and_accuracy_and_refuses_version_1() {
    let (_, _, model) = bake(0.05);
    let bytes = model.to_bytes();
    let back = Model::from_bytes(&bytes).expect("reads back");
    assert_eq!(back, model);
    let mut old = bytes.clone();
    old[8..12].copy_from_slice(&1u32.to_le_bytes());
    let e = Model::from_bytes(&old).unwrap_err().to_string();
    assert!(e.contains("re-bake"), "{e}");
}

#[test]
fn all_probe_images_at_once_equal_the_per_probe_twin() {
    let (source, set, selection) = bake(0.05);
    let cs = CompressSettings {
        tolerance: 0.02,
        method: Method::Adaptive,
        ..CompressSettings::default()
    };
    let (basis, _) = compress::compress(&source, &cs, &|_| {}).expect("compresses");
    let reference = ProbeReference::new(&source, &set).expect("reference");
    for model in [&selection, &basis] {
        let all = model_images(model, &set);
        for k in [0, set.len() / 2, set.len() - 1] {
            let one = model_image(model, set.probe(k));
            for (p, v) in one.iter().enumerate() {
                assert!(
                    (all[(p, k)] - v).abs() <= 1e-9 * (1.0 + v.abs()),
                    "pixel {p}"
                );
            }
        }
        let once = reference.errors(model, &set).expect("errors");
        assert_eq!(once, probe_errors(model, &source, &set).expect("errors"));
        assert!(once.worst > 0.0 && once.worst.is_finite());
    }
}
