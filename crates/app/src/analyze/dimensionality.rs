//! Dimensionality of the raw transport versus patch area (paper Figs. 5, 7), around regions
//! classified from T itself: the most shadowed, the most glossy, the most mixed, and the centre.

use std::path::Path;

use compress::analysis;
use plotters::chart::SeriesLabelPosition;
use serde_json::{Value, json};

use super::Scene;
use super::figure::{Figures, f, save};
use super::patch_cost::SIDES;
use super::plot::{Kind, Plot, Series};

/// The active pixel nearest to `(fx·w, fy·h)`.
fn nearest_active(d: &compress::DenseSource, fx: f64, fy: f64) -> Option<(usize, usize)> {
    let (tx, ty) = (fx * d.width as f64, fy * d.height as f64);
    (0..d.width * d.height)
        .filter(|&p| d.mask[p])
        .map(|p| (p % d.width, p / d.width))
        .min_by(|a, b| {
            let da = (a.0 as f64 - tx).powi(2) + (a.1 as f64 - ty).powi(2);
            let db = (b.0 as f64 - tx).powi(2) + (b.1 as f64 - ty).powi(2);
            da.total_cmp(&db)
        })
}

/// Per-pixel shadow fraction and glossiness read off T itself: over the lights above the
/// surface (`n·ω > 0.1`), the ratio `T_j / (n·ω_j dω_j)` is constant for an unshadowed diffuse
/// pixel; the fraction of those lights whose ratio is below 5 % of the median is the shadow
/// fraction, and the ratio's coefficient of variation over the others is the glossiness.
fn shadow_and_gloss(sc: &Scene) -> (Vec<f64>, Vec<f64>) {
    let d = &sc.dense;
    let cube = bake::Cubemap::new(sc.settings.cube);
    let (mut shadow, mut gloss) = (vec![0.0; d.mask.len()], vec![0.0; d.mask.len()]);
    for (x, row) in d.t.chunks_exact(d.lights).enumerate() {
        if !d.mask[x] {
            continue;
        }
        let n = glam::DVec3::new(
            sc.normal[x][0] as f64,
            sc.normal[x][1] as f64,
            sc.normal[x][2] as f64,
        );
        let mut ratios: Vec<f64> = (0..d.lights)
            .filter_map(|j| {
                let c = n.dot(cube.direction(j));
                (c > 0.1).then(|| row[j] as f64 / (c * cube.solid_angle(j)))
            })
            .collect();
        if ratios.is_empty() {
            continue;
        }
        ratios.sort_by(f64::total_cmp);
        let med = ratios[ratios.len() / 2];
        let lit: Vec<f64> = ratios
            .iter()
            .copied()
            .filter(|&r| r >= 0.05 * med)
            .collect();
        shadow[x] = 1.0 - lit.len() as f64 / ratios.len() as f64;
        let mean = lit.iter().sum::<f64>() / lit.len().max(1) as f64;
        let var = lit.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / lit.len().max(1) as f64;
        gloss[x] = if mean > 0.0 { var.sqrt() / mean } else { 0.0 };
    }
    (shadow, gloss)
}

/// Mean of `v` over the active pixels of the `(2k+1)²` window around each pixel.
fn box_mean(d: &compress::DenseSource, v: &[f64], k: usize) -> Vec<f64> {
    let (w, h) = (d.width, d.height);
    (0..w * h)
        .map(|p| {
            let (px, py) = (p % w, p / w);
            let (mut s, mut c) = (0.0, 0usize);
            for y in py.saturating_sub(k)..(py + k + 1).min(h) {
                for x in px.saturating_sub(k)..(px + k + 1).min(w) {
                    if d.mask[y * w + x] {
                        s += v[y * w + x];
                        c += 1;
                    }
                }
            }
            if c > 0 { s / c as f64 } else { 0.0 }
        })
        .collect()
}

/// Patch centres for Fig. 7: the most shadowed, the most glossy and the most mixed active
/// region (window means of [`shadow_and_gloss`]), and the active pixel nearest the centre.
fn region_centres(sc: &Scene) -> Vec<(&'static str, (usize, usize))> {
    let d = &sc.dense;
    let (s, g) = shadow_and_gloss(sc);
    let k = (d.width.min(d.height) / 16).max(1);
    let (s, g) = (box_mean(d, &s, k), box_mean(d, &g, k));
    let norm = |v: &[f64]| {
        let m = v.iter().copied().fold(0.0, f64::max);
        v.iter()
            .map(|x| if m > 0.0 { x / m } else { 0.0 })
            .collect::<Vec<_>>()
    };
    let (s, g) = (norm(&s), norm(&g));
    let best = |score: &dyn Fn(usize) -> f64| {
        (0..d.mask.len())
            .filter(|&p| d.mask[p])
            .max_by(|&a, &b| score(a).total_cmp(&score(b)))
            .map(|p| (p % d.width, p / d.width))
    };
    let mut out: Vec<(&'static str, (usize, usize))> = Vec::new();
    let picks: [(&'static str, Option<(usize, usize)>); 4] = [
        ("shadowed", best(&|p| s[p] - g[p])),
        ("glossy", best(&|p| g[p] - s[p])),
        ("mixed", best(&|p| s[p].min(g[p]))),
        ("centre", nearest_active(d, 0.5, 0.5)),
    ];
    for (name, c) in picks {
        if let Some(c) = c
            && !out.iter().any(|(_, o)| *o == c)
        {
            out.push((name, c));
        }
    }
    out
}

/// Dimensionality of the raw T versus patch area at several centres (Figs. 5, 7).
pub(crate) fn dimensionality(
    sc: &Scene,
    out: &Path,
    summary: &mut Value,
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let d = &sc.dense;
    let side_max = d.width.min(d.height) / 2;
    let sides: Vec<usize> = SIDES
        .into_iter()
        .filter(|&s| s <= side_max.max(2))
        .collect();
    let centres = region_centres(sc);
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut slopes = Vec::new();
    for (i, (region, c)) in centres.iter().enumerate() {
        let c = *c;
        let curve = analysis::dimensionality_vs_area(d, c, &sides, 0.9995)?;
        let slope = curve.slope.unwrap_or(f64::NAN);
        slopes.push(json!({ "region": region, "centre": [c.0, c.1], "slope": curve.slope }));
        series.push(
            Series::new(
                format!("{region} ({}, {}): slope {slope:.2}", c.0, c.1),
                curve
                    .points
                    .iter()
                    .map(|p| (p.area as f64, p.n as f64))
                    .collect(),
                Kind::LinePoints,
            )
            .colour(i),
        );
        for p in &curve.points {
            rows.push(vec![
                region.to_string(),
                c.0.to_string(),
                c.1.to_string(),
                p.size.to_string(),
                p.area.to_string(),
                p.n.to_string(),
                f(slope),
            ]);
        }
    }
    let plot = Plot {
        title: "dimensionality of T versus patch area (99.95 % energy)".into(),
        x_label: "patch area, active pixels".into(),
        y_label: "dimensionality n".into(),
        log_x: true,
        log_y: true,
        legend: Some(SeriesLabelPosition::UpperLeft),
        series,
    };
    save(
        out,
        "dimensionality",
        "Figs. 5, 7: dimensionality of the raw transport rows of square patches versus patch \
         area, log–log, around the most shadowed, the most glossy and the most mixed region \
         (classified from T itself) and the image centre; the paper predicts slope 1 for \
         glossy reflection and about ½ for cast shadows.",
        &plot,
        &[
            "region", "centre_x", "centre_y", "side", "area", "n", "slope",
        ],
        &rows,
        figures,
    )?;
    summary["dimensionality"] = json!(slopes);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shadow_and_gloss_are_read_off_t() {
        let cube = bake::Cubemap::new(4);
        let l = cube.lights();
        let n = glam::DVec3::Y;
        let mut t = vec![0f32; 3 * l];
        for j in 0..l {
            let w = cube.direction(j);
            let diffuse = n.dot(w).max(0.0) * cube.solid_angle(j);
            t[j] = diffuse as f32;
            // Pixel 1: every light with x > 0 is blocked.
            t[l + j] = if w.x > 0.0 { 0.0 } else { diffuse as f32 };
            // Pixel 2: a Phong lobe around +Y on top of the diffuse term.
            t[2 * l + j] = (diffuse * (1.0 + 10.0 * n.dot(w).max(0.0).powi(20))) as f32;
        }
        let sc = Scene {
            scene: bake::Scene::new(),
            settings: bake::BakeSettings {
                width: 3,
                height: 1,
                cube: 4,
                ..Default::default()
            },
            dense: compress::DenseSource {
                width: 3,
                height: 1,
                lights: l,
                t,
                mask: vec![true; 3],
            },
            albedo: vec![[1.0; 3]; 3],
            normal: vec![[0.0, 1.0, 0.0]; 3],
        };
        let (s, g) = shadow_and_gloss(&sc);
        assert!(s[0] == 0.0 && g[0] < 1e-5, "diffuse: {} {}", s[0], g[0]);
        assert!(
            (0.35..0.65).contains(&s[1]) && g[1] < 1e-5,
            "half shadowed: {} {}",
            s[1],
            g[1]
        );
        assert!(s[2] == 0.0 && g[2] > 0.5, "glossy: {} {}", s[2], g[2]);
    }
}
