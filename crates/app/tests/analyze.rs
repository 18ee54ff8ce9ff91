//! `relight analyze --quick` end to end on a tiny default-scene model (32², R = 8; the
//! resolution study at 32² and 64², re-baked at R = 4): the CSVs parse, the Pareto fronts are
//! monotone and undominated, the flatland and spherical-cap curves agree, the resolution-scaling
//! ratio is reported beside its prediction, every plot is a real PNG.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn relight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_relight"))
        .args(args)
        .output()
        .expect("the relight binary runs")
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("relight-analyze-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Bakes the tiny model and analyses it once for all tests.
fn analysis() -> &'static Path {
    static OUT: OnceLock<PathBuf> = OnceLock::new();
    OUT.get_or_init(|| {
        let d = dir();
        let model = d.join("tiny.relight");
        let m = model.to_str().unwrap();
        let out = relight(&[
            "bake", "default", "--res", "32", "--cube", "8", "-q", "-o", m,
        ]);
        assert!(
            out.status.success(),
            "bake failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let o = d.join("analysis");
        // The study's flags: unsorted sides, and a cube below the model's (so every side is
        // re-baked rather than the model's own T reused).
        let mut args = vec![
            "analyze",
            m,
            "-o",
            o.to_str().unwrap(),
            "--quick",
            "--resolutions",
            "64,32",
            "--scaling-cube",
            "4",
        ];
        if std::env::var("RELIGHT_NO_GPU").is_ok_and(|v| !v.is_empty() && v != "0") {
            args.push("--cpu");
        }
        let out = relight(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "analyze failed:\n{err}");
        assert!(
            err.contains("accuracy versus time"),
            "progress goes to stderr:\n{err}"
        );
        std::fs::write(d.join("analyze.stderr"), err.as_bytes()).unwrap();
        o
    })
}

/// A CSV as header → column of strings; every row has the header's field count.
fn csv(name: &str) -> (Vec<String>, Vec<HashMap<String, String>>) {
    let path = analysis().join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("a header")
        .split(',')
        .map(String::from)
        .collect();
    let rows: Vec<HashMap<String, String>> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(
                f.len(),
                header.len(),
                "{name}: row {l:?} has {} fields",
                f.len()
            );
            header
                .iter()
                .cloned()
                .zip(f.iter().map(|s| s.to_string()))
                .collect()
        })
        .collect();
    assert!(!rows.is_empty(), "{name} has no rows");
    (header, rows)
}

fn num(row: &HashMap<String, String>, key: &str) -> f64 {
    row[key]
        .parse()
        .unwrap_or_else(|_| panic!("{key} = {:?} is not a number", row[key]))
}

const STEMS: [&str; 12] = [
    "accuracy_time",
    "accuracy_cost",
    "cost_blocks",
    "cost_cpca",
    "cost_resolution",
    "scaling",
    "block_sizes",
    "dimensionality",
    "flatland_spectrum",
    "flatland_dimensionality",
    "sh_spectrum",
    "sh_scale",
];

#[test]
fn every_csv_parses_into_numbers() {
    let text_columns = [
        "method",
        "timer",
        "best_method",
        "region",
        "lobe",
        "pareto_time",
        "pareto_cost",
    ];
    for stem in STEMS {
        let (header, rows) = csv(&format!("{stem}.csv"));
        for r in &rows {
            for h in &header {
                if text_columns.contains(&h.as_str()) {
                    continue;
                }
                let v = &r[h];
                assert!(
                    v == "nan" || v.parse::<f64>().is_ok(),
                    "{stem}.csv: {h} = {v:?}"
                );
            }
        }
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(analysis().join("summary.json")).unwrap())
            .expect("summary.json is JSON");
    assert_eq!(summary["width"], 32);
    assert_eq!(summary["lights"], 6 * 8 * 8);
    let regions: Vec<&str> = summary["dimensionality"]
        .as_array()
        .expect("dimensionality slopes")
        .iter()
        .filter_map(|c| c["region"].as_str())
        .collect();
    assert!(
        regions.contains(&"centre") && regions.len() >= 3,
        "{regions:?}"
    );
}

#[test]
fn every_compression_meets_its_tolerance() {
    let (_, rows) = csv("accuracy_time.csv");
    let methods: std::collections::HashSet<&str> =
        rows.iter().map(|r| r["method"].as_str()).collect();
    assert!(
        methods.len() >= 5 && methods.contains("image-adaptive"),
        "methods swept: {methods:?}"
    );
    for r in &rows {
        let tol = num(r, "tolerance");
        let (worst, median) = (num(r, "image_error_worst"), num(r, "image_error_median"));
        assert!(worst > 0.0 && median > 0.0 && median <= worst, "{r:?}");
        assert!(num(r, "image_p95_worst") > 0.0, "{r:?}");
        assert!(num(r, "frame_ms") >= num(r, "frame_ms_min") && num(r, "frame_ms_min") > 0.0);
        if r["method"] == "image-adaptive" {
            // Its tolerance is the image error, measured here against the exact T (every
            // pixel of a 32² image is in its floor sample, so the floors agree).
            assert!(
                worst <= tol * 1.001,
                "image-adaptive at ε = {tol}: worst {worst}"
            );
        } else {
            let e = num(r, "rel_error_T");
            assert!(
                e <= tol * 1.001,
                "{} at ε = {tol}: ‖T − T̃‖/‖T‖ = {e}",
                r["method"]
            );
            // Not a theorem, a sanity bound: the truncated directions carry little of a real
            // environment's energy, so the plain relit error sits well below ε.
            assert!(num(r, "env_rel_rms") < tol, "{r:?}");
        }
    }
}

#[test]
fn every_method_is_compared_at_the_default_models_error() {
    let text = std::fs::read_to_string(analysis().join("summary.json")).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    let acc = &summary["accuracy"];
    let worst = acc["default"]["image_error_worst"]
        .as_f64()
        .expect("default point");
    assert_eq!(acc["default"]["method"], "image-adaptive");
    let at = acc["at_default_error"].as_object().expect("comparison");
    assert!(at.len() >= 5, "{at:?}");
    for (method, v) in at {
        if v["reached"] == false {
            assert!(v["least_error"].as_f64().unwrap() > worst, "{method}: {v}");
        } else {
            assert!(
                v["image_error_worst"].as_f64().unwrap() <= worst,
                "{method}: {v}"
            );
            assert!(
                v["cost_over_default"].as_f64().unwrap() > 0.0,
                "{method}: {v}"
            );
        }
    }
}

fn check_front(x_key: &str, flag: &str) {
    let (_, rows) = csv("accuracy_time.csv");
    let pts: Vec<(f64, f64, bool)> = rows
        .iter()
        .map(|r| {
            (
                num(r, x_key),
                num(r, "image_error_worst"),
                r[flag] == "true",
            )
        })
        .collect();
    let mut front: Vec<(f64, f64)> = pts.iter().filter(|p| p.2).map(|p| (p.0, p.1)).collect();
    assert!(!front.is_empty());
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    for w in front.windows(2) {
        assert!(
            w[1].0 >= w[0].0 && w[1].1 < w[0].1,
            "{flag}: front not monotone: {w:?}"
        );
    }
    for &(x, e, on) in &pts {
        let dominated = pts.iter().any(|q| q.0 <= x && q.1 < e);
        assert_eq!(on, !dominated, "{flag}: point ({x}, {e}) marked {on}");
    }
}

#[test]
fn pareto_fronts_are_monotone_and_undominated() {
    check_front("frame_ms_min", "pareto_time");
    check_front("cost_per_pixel", "pareto_cost");
}

#[test]
fn flatland_eigenvalues_agree_with_the_dft() {
    let (_, rows) = csv("flatland_spectrum.csv");
    let phong: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r["lobe"] == "phong s=50")
        .map(|r| (num(r, "eigenvalue"), num(r, "dft")))
        .collect();
    assert!(phong.len() >= 64);
    let l0 = phong[0].0;
    let worst = phong.iter().map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / l0;
    assert!(worst < 0.1, "max |λ_r − DFT_r| / λ_0 = {worst}");
    let dim = |v: Vec<f64>| {
        let total: f64 = v.iter().map(|x| x.max(0.0)).sum();
        let mut acc = 0.0;
        v.iter()
            .take_while(|&&x| {
                acc += x.max(0.0);
                acc - x.max(0.0) < 0.999 * total
            })
            .count()
    };
    let (ne, nd) = (
        dim(phong.iter().map(|p| p.0).collect()),
        dim(phong.iter().map(|p| p.1).collect()),
    );
    assert!(
        ne.abs_diff(nd) <= 2,
        "dimensionality {ne} (Toeplitz) vs {nd} (DFT)"
    );

    let (_, rows) = csv("flatland_dimensionality.csv");
    let n_at = |lobe: &str| -> Vec<f64> {
        rows.iter()
            .filter(|r| r["lobe"] == lobe)
            .map(|r| num(r, "n"))
            .collect()
    };
    let (s50, s200) = (n_at("phong s=50"), n_at("phong s=200"));
    assert_eq!(s50.len(), s200.len());
    // A sharper lobe has more bandwidth: at least as many dimensions at every β, and n grows with β.
    assert!(
        s50.iter().zip(&s200).all(|(a, b)| b >= a),
        "{s50:?} vs {s200:?}"
    );
    assert!(s50.last() > s50.first());
}

#[test]
fn cap_eigenvalues_follow_the_stretched_coefficients() {
    let (_, rows) = csv("sh_spectrum.csv");
    let mut betas: Vec<f64> = rows.iter().map(|r| num(r, "beta")).collect();
    betas.dedup();
    assert_eq!(betas.len(), 2, "β = π/4 and π/2");
    for beta in betas {
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| num(r, "beta") == beta)
            .map(|r| (num(r, "eigenvalue_m0"), num(r, "coefficient")))
            .collect();
        // The tolerances of the unit test: the leading values within 5 %, every other l within
        // 2 % of λ_0, the 0.1 % bandwidths within one degree.
        let l0 = pts[0].0;
        assert!(
            (pts[0].1 / l0 - 1.0).abs() < 0.05,
            "β = {beta}: {:?}",
            pts[0]
        );
        let worst = pts[1..]
            .iter()
            .map(|(e, c)| (e - c).abs())
            .fold(0.0, f64::max)
            / l0;
        assert!(worst < 0.02, "β = {beta}: max |λ_l − c_l| / λ_0 = {worst}");
        let bandwidth = |sel: fn(&(f64, f64)) -> f64| {
            pts.iter()
                .take_while(|p| sel(p) >= 1e-3 * sel(&pts[0]))
                .count()
        };
        let (be, bc) = (bandwidth(|p| p.0), bandwidth(|p| p.1));
        assert!(be.abs_diff(bc) <= 1, "β = {beta}: bandwidths {be} vs {bc}");
    }

    let (_, rows) = csv("sh_scale.csv");
    let s200: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| num(r, "s") == 200.0)
        .map(|r| (num(r, "G_2l"), num(r, "quarter_G_prime_l")))
        .collect();
    let g0 = s200[0].0;
    let high: Vec<f64> = s200[20..]
        .iter()
        .take_while(|p| p.0 >= 1e-12 * g0)
        .map(|p| p.1 / p.0)
        .collect();
    assert!(high.len() >= 10, "{} degrees from l = 20", high.len());
    assert!(
        high.iter().all(|r| (1.0 / 1.5..1.5).contains(r)),
        "¼G′_l / G_2l for l ≥ 20: {high:?}"
    );
}

#[test]
fn resolution_scaling_is_reported_beside_the_prediction() {
    let (_, rows) = csv("scaling.csv");
    assert_eq!(rows.len(), 2, "--resolutions 64,32");
    assert_eq!(num(&rows[0], "res"), 32.0);
    assert_eq!(num(&rows[1], "res"), 64.0);
    assert!(
        rows.iter().all(|r| num(r, "cube") == 4.0),
        "--scaling-cube 4"
    );
    assert_eq!(rows[0]["measured_ratio"], "nan");
    assert_eq!(rows[0]["predicted_ratio"], "nan");
    let measured = num(&rows[1], "measured_ratio");
    let expect = num(&rows[1], "min_cost_total") / num(&rows[0], "min_cost_total");
    assert!(
        (measured - expect).abs() < 1e-4 * expect,
        "{measured} vs {expect}"
    );
    // The prediction for a doubling is (2μ)² with μ estimated at the smaller size.
    let mu = num(&rows[0], "mu_binary");
    let predicted = num(&rows[1], "predicted_ratio");
    assert!(mu > 0.0 && mu <= 1.0, "μ = {mu}");
    assert!(
        (predicted - 4.0 * mu * mu).abs() < 1e-4,
        "(2μ)² = {predicted}, μ = {mu}"
    );
    // Re-baked at R = 4, and the captions say so.
    let (_, cands) = csv("cost_resolution.csv");
    let index = std::fs::read_to_string(analysis().join("index.html")).unwrap();
    assert!(index.contains("smaller cube R = 4"), "{index}");
    // One progress line per resolution, with the ratio beside its prediction on the second.
    let err = std::fs::read_to_string(analysis().parent().unwrap().join("analyze.stderr")).unwrap();
    let line = |tag: &str| err.lines().find(|l| l.contains(tag)).map(str::to_string);
    assert!(line("32×32: ").is_some(), "{err}");
    let second = line("64×64: ").unwrap_or_else(|| panic!("no 64² progress line:\n{err}"));
    assert!(
        second.contains(&format!("×{measured:.2}"))
            && second.contains(&format!("{predicted:.2} predicted")),
        "{second}"
    );
    // Fixed blocks at two sizes around the optimum, beside the quadtree, at each side.
    for res in ["32", "64"] {
        let methods: Vec<&str> = cands
            .iter()
            .filter(|c| c["res"] == res)
            .map(|c| c["method"].as_str())
            .collect();
        assert!(
            methods.contains(&"adaptive")
                && methods.iter().filter(|m| m.starts_with("blocks:")).count() == 2,
            "{res}: {methods:?}"
        );
    }
    // The minimum over the candidates is the smallest candidate cost at each resolution.
    for r in &rows {
        let min = cands
            .iter()
            .filter(|c| c["res"] == r["res"])
            .map(|c| num(c, "cost_total"))
            .fold(f64::INFINITY, f64::min);
        assert_eq!(min, num(r, "min_cost_total"));
    }
}

#[test]
fn every_plot_is_a_nontrivial_png_listed_in_the_index() {
    let index = std::fs::read_to_string(analysis().join("index.html")).unwrap();
    for stem in STEMS {
        let png = std::fs::read(analysis().join(format!("{stem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stem}.png");
        assert!(
            png.len() > 10_000 && png.len() < 150_000,
            "{stem}.png is {} bytes",
            png.len()
        );
        assert!(
            index.contains(&format!("{stem}.png")),
            "index.html lacks {stem}"
        );
    }
}

#[test]
fn large_models_are_refused_without_force() {
    let d = dir();
    let model = d.join("bigcube.relight");
    let m = model.to_str().unwrap();
    let out = relight(&[
        "bake", "default", "--res", "8", "--cube", "20", "-q", "-o", m,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = relight(&["analyze", m, "-o", d.join("big").to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--force") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn study_sides_out_of_range_are_refused() {
    let d = dir();
    let model = d.join("small.relight");
    let m = model.to_str().unwrap();
    let out = relight(&[
        "bake", "default", "--res", "8", "--cube", "4", "-q", "-o", m,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (flag, value, hint) in [
        ("--resolutions", "64,1024", "--force"),
        ("--resolutions", "4", "from 8 to 512"),
        ("--scaling-cube", "0", "expected 1 to 16"),
        ("--methods", "global,pca", "unknown method"),
        ("--tolerances", "0.01,0", "between 0 and 1"),
        ("--image-tolerances", "1.5", "between 0 and 1"),
        ("--parts", "everything", "invalid value"),
    ] {
        let o = d.join("refused");
        let out = relight(&["analyze", m, "-o", o.to_str().unwrap(), flag, value]);
        assert!(!out.status.success(), "{flag} {value} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(hint) && !err.contains("panicked"),
            "{flag} {value}: {err}"
        );
        // Refused before any work: nothing written.
        assert!(!o.join("index.html").exists());
    }
}

#[test]
fn parts_runs_only_the_analyses_asked_for() {
    let d = dir();
    let model = d.join("parts.relight");
    let m = model.to_str().unwrap();
    let out = relight(&[
        "bake", "default", "--res", "16", "--cube", "4", "-q", "-o", m,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let o = d.join("parts");
    let mut args = vec![
        "analyze",
        m,
        "-o",
        o.to_str().unwrap(),
        "--parts",
        "accuracy",
        "--methods",
        "global,image-adaptive",
        "--tolerances",
        "0.02",
        "--image-tolerances",
        "0.05",
        "-q",
    ];
    if std::env::var("RELIGHT_NO_GPU").is_ok_and(|v| !v.is_empty() && v != "0") {
        args.push("--cpu");
    }
    let out = relight(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(o.join("accuracy_time.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    assert!(rows[0].starts_with("global,0.02,") && rows[1].starts_with("image-adaptive,0.05,"));
    assert!(!o.join("cost_blocks.png").exists() && !o.join("flatland_spectrum.png").exists());
}
