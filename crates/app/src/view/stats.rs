//! What the panels show about a loaded model, computed once when it loads: cost figures, the
//! `n_i` colour legend, the histogram of block sizes (paper Fig. 9d, e), dimensionality versus
//! patch area with its fitted slope (paper Figs. 5, 7), and the effect plan from `meta_json`.

/// Overlay colours, one per legend bin of `n_i` (low to high). Saturated so that the Xvfb test
/// can tell overlay pixels from the relit image.
pub(crate) const PALETTE: [[u8; 3]; 8] = [
    [40, 90, 255],
    [0, 200, 255],
    [0, 230, 120],
    [170, 255, 0],
    [255, 230, 0],
    [255, 140, 0],
    [255, 40, 40],
    [255, 0, 200],
];

/// Legend of the overlay: bin `k` holds `n_i` in `[edges[k], edges[k+1])` (the last bin is
/// closed).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Legend {
    /// Bin edges, `bins + 1` of them, ascending.
    pub(crate) edges: Vec<u32>,
}

impl Legend {
    /// Bins covering `n_min..=n_max` with at most [`PALETTE`]`.len()` bins of equal integer width.
    pub(crate) fn new(n_min: u32, n_max: u32) -> Self {
        let span = n_max.saturating_sub(n_min) + 1;
        let bins = PALETTE.len() as u32;
        let width = span.div_ceil(bins).max(1);
        let count = span.div_ceil(width);
        let edges = (0..=count).map(|k| n_min + k * width).collect();
        Self { edges }
    }

    /// Number of bins.
    pub(crate) fn bins(&self) -> usize {
        self.edges.len() - 1
    }

    /// Bin of `n`.
    pub(crate) fn bin(&self, n: u32) -> usize {
        let k = self.edges.partition_point(|&e| e <= n);
        k.saturating_sub(1).min(self.bins() - 1)
    }

    /// Overlay colour of `n`.
    pub(crate) fn color(&self, n: u32) -> [u8; 3] {
        PALETTE[self.bin(n)]
    }

    /// Text of bin `k`, e.g. `4–7` or `12`.
    pub(crate) fn bin_label(&self, k: usize) -> String {
        let (lo, hi) = (self.edges[k], self.edges[k + 1] - 1);
        if lo == hi {
            format!("{lo}")
        } else {
            format!("{lo}–{hi}")
        }
    }
}

/// One bar of the block-size histogram.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SizeBar {
    /// Side of the bucket's blocks in pixels (blocks are bucketed by the power of two nearest
    /// to `√p`).
    pub(crate) side: u32,
    /// Number of blocks in the bucket.
    pub(crate) blocks: usize,
    /// Fraction of the active pixels those blocks cover.
    pub(crate) pixel_fraction: f64,
}

/// One point of the dimensionality plot: blocks of area `area` have on average `mean_n` bases.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DimPoint {
    /// Patch area `p` in pixels.
    pub(crate) area: u32,
    /// Mean `n_i` of the blocks of that area.
    pub(crate) mean_n: f64,
}

/// A dimensionality curve for the plot: `(area p, n)` points and their log–log slope.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DimSeries {
    /// What the points are ("raw T at (64, 64)", "blocks").
    pub(crate) label: String,
    /// `(p, n)` points.
    pub(crate) points: Vec<(f64, f64)>,
    /// Least-squares slope of `ln n` on `ln p`.
    pub(crate) slope: Option<f64>,
    /// Whether the points form one curve (growing patches) rather than a scatter.
    pub(crate) connect: bool,
}

/// One effect of the plan, as stored in the model's `meta_json`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EffectLine {
    /// Effect name (`shadows`, `glossy`, `interreflection`).
    pub(crate) name: String,
    /// Whether it was simulated.
    pub(crate) on: Option<bool>,
    /// Why.
    pub(crate) reason: String,
    /// Seconds it cost to bake.
    pub(crate) seconds: Option<f64>,
    /// Rays it cost.
    pub(crate) rays: Option<u64>,
    /// Whether the setting was forced (`on`/`off`) rather than decided by the plan.
    pub(crate) forced: Option<bool>,
}

/// Everything the panels show about a model.
#[derive(Clone, Debug)]
pub(crate) struct ModelStats {
    /// Image size.
    pub(crate) width: u32,
    /// Image height.
    pub(crate) height: u32,
    /// Lights `l = 6 R²`.
    pub(crate) lights: usize,
    /// Global basis count `N`.
    pub(crate) n_global: u32,
    /// Active pixels `P`.
    pub(crate) active_pixels: usize,
    /// Number of blocks.
    pub(crate) blocks: usize,
    /// `c/p` of the full model.
    pub(crate) cost_per_pixel: f64,
    /// `Σ n_i (N + p_i)` of the full model.
    pub(crate) cost_total: u64,
    /// Bytes of the model's factors (`V_g`, `U`, `W` as f32): what an upload would move.
    pub(crate) factor_bytes: u64,
    /// Method that built the model.
    pub(crate) method: String,
    /// Tolerance it was built for.
    pub(crate) tolerance: f64,
    /// Achieved relative error.
    pub(crate) rel_error: f64,
    /// Colour legend of `n_i`.
    pub(crate) legend: Legend,
    /// Block-size histogram, by ascending side.
    pub(crate) sizes: Vec<SizeBar>,
    /// Dimensionality versus patch area: the raw-transport curves a bake measured (paper
    /// Fig. 7, in `meta_json.dimensionality`), else the model's blocks (`n_i` against `p_i`).
    pub(crate) dims: Vec<DimSeries>,
    /// Effect plan text, if the model has one.
    pub(crate) plan: Option<String>,
    /// The effects and their bake cost.
    pub(crate) effects: Vec<EffectLine>,
}

impl ModelStats {
    /// Summarises `model`.
    pub(crate) fn new(model: &compress::Model) -> Self {
        let blocks = &model.blocks;
        let n_min = blocks.iter().map(|b| b.n).min().unwrap_or(0);
        let n_max = blocks.iter().map(|b| b.n).max().unwrap_or(0);
        let meta: serde_json::Value =
            serde_json::from_str(&model.meta_json).unwrap_or(serde_json::Value::Null);
        Self {
            width: model.width,
            height: model.height,
            lights: model.lights(),
            n_global: model.n_global,
            active_pixels: model.active_pixels(),
            blocks: blocks.len(),
            cost_per_pixel: model.cost_per_pixel(),
            cost_total: model.cost_total(),
            factor_bytes: 4 * (model.basis.len() + model.u.len() + model.w.len()) as u64,
            method: model.method.clone(),
            tolerance: model.tolerance,
            rel_error: model.error.rel_error,
            legend: Legend::new(n_min, n_max),
            sizes: size_histogram(blocks),
            dims: dim_series(&meta, blocks),
            plan: plan_text(&meta),
            effects: effects(&meta),
        }
    }

    /// Speed-up over global PCA, `N / (c/p)`.
    pub(crate) fn speedup_global(&self, cost_per_pixel: f64) -> f64 {
        self.n_global as f64 / cost_per_pixel.max(f64::MIN_POSITIVE)
    }

    /// Speed-up over the dense product `T L`, `l / (c/p)`.
    pub(crate) fn speedup_dense(&self, cost_per_pixel: f64) -> f64 {
        self.lights as f64 / cost_per_pixel.max(f64::MIN_POSITIVE)
    }
}

/// Power of two nearest to `√p` (in the log sense), at least 1.
fn side_bucket(p: u32) -> u32 {
    if p <= 1 {
        return 1;
    }
    let k = (0.5 * (p as f64).log2()).round() as u32;
    1u32 << k.min(31)
}

fn size_histogram(blocks: &[compress::Block]) -> Vec<SizeBar> {
    let total: u64 = blocks.iter().map(|b| b.p as u64).sum();
    let mut bars: std::collections::BTreeMap<u32, (usize, u64)> = Default::default();
    for b in blocks {
        let e = bars.entry(side_bucket(b.p)).or_default();
        e.0 += 1;
        e.1 += b.p as u64;
    }
    bars.into_iter()
        .map(|(side, (n, px))| SizeBar {
            side,
            blocks: n,
            pixel_fraction: px as f64 / total.max(1) as f64,
        })
        .collect()
}

fn dims_by_area(blocks: &[compress::Block]) -> Vec<DimPoint> {
    let mut by_area: std::collections::BTreeMap<u32, (u64, usize)> = Default::default();
    for b in blocks.iter().filter(|b| b.p > 0) {
        let e = by_area.entry(b.p).or_default();
        e.0 += b.n as u64;
        e.1 += 1;
    }
    by_area
        .into_iter()
        .map(|(area, (sum, count))| DimPoint {
            area,
            mean_n: sum as f64 / count as f64,
        })
        .collect()
}

/// The curves of `meta.dimensionality` (as written by the app's bake: a list of
/// `{centre: [x, y], curve: {points: [{area, n}], slope}}`), else one series from the blocks.
fn dim_series(meta: &serde_json::Value, blocks: &[compress::Block]) -> Vec<DimSeries> {
    let measured: Vec<DimSeries> = meta
        .get("dimensionality")
        .and_then(|d| d.as_array())
        .into_iter()
        .flatten()
        .filter_map(|c| {
            let centre = c.get("centre")?.as_array()?;
            let curve = c.get("curve")?;
            let points = curve
                .get("points")?
                .as_array()?
                .iter()
                .filter_map(|p| Some((p.get("area")?.as_f64()?, p.get("n")?.as_f64()?)))
                .collect();
            Some(DimSeries {
                label: format!(
                    "raw T at ({}, {})",
                    centre.first()?.as_u64()?,
                    centre.get(1)?.as_u64()?
                ),
                points,
                slope: curve.get("slope").and_then(|s| s.as_f64()),
                connect: true,
            })
        })
        .collect();
    if !measured.is_empty() {
        return measured;
    }
    vec![DimSeries {
        label: "blocks n_i vs p_i".to_string(),
        points: dims_by_area(blocks)
            .iter()
            .map(|d| (d.area as f64, d.mean_n))
            .collect(),
        slope: dim_slope(blocks),
        connect: false,
    }]
}

/// Least-squares slope of `ln n` on `ln p`; `None` with fewer than two distinct areas.
fn dim_slope(blocks: &[compress::Block]) -> Option<f64> {
    let pts: Vec<(f64, f64)> = blocks
        .iter()
        .filter(|b| b.n > 0 && b.p > 0)
        .map(|b| ((b.p as f64).ln(), (b.n as f64).ln()))
        .collect();
    let m = pts.len() as f64;
    if pts.len() < 2 {
        return None;
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / m;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / m;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 1e-12).then(|| sxy / sxx)
}

/// The plan's own figures: a text plan as it is, or the scalar entries of an object plan
/// (`bounces = 0, indirect_paths = 0`); per-effect entries go to [`effects`].
fn plan_text(meta: &serde_json::Value) -> Option<String> {
    match meta.get("plan")? {
        serde_json::Value::String(s) => Some(s.clone()),
        serde_json::Value::Object(map) => {
            let scalars: Vec<String> = map
                .iter()
                .filter(|(_, v)| !v.is_object() && !v.is_array())
                .map(|(k, v)| format!("{k} = {v}"))
                .collect();
            (!scalars.is_empty()).then(|| scalars.join(", "))
        }
        _ => None,
    }
}

/// Effects from `meta.effects` (an object keyed by effect name, or an array of objects with a
/// `name`), completed by the plan's entry of the same name (`forced`, `reason`).
fn effects(meta: &serde_json::Value) -> Vec<EffectLine> {
    let plan = meta.get("plan");
    let line = |name: String, v: &serde_json::Value| {
        let p = plan.and_then(|p| p.get(&name));
        let get = |k: &str| v.get(k).or_else(|| p.and_then(|p| p.get(k)));
        EffectLine {
            on: get("on").and_then(|x| x.as_bool()),
            reason: get("reason")
                .and_then(|x| x.as_str())
                .unwrap_or_default()
                .to_string(),
            seconds: v.get("seconds").and_then(|x| x.as_f64()),
            rays: v.get("rays").and_then(|x| x.as_u64()),
            forced: get("forced").and_then(|x| x.as_bool()),
            name,
        }
    };
    match meta.get("effects") {
        Some(serde_json::Value::Object(map)) => {
            map.iter().map(|(k, v)| line(k.clone(), v)).collect()
        }
        Some(serde_json::Value::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let name = v
                    .get("name")
                    .and_then(|x| x.as_str())
                    .map(str::to_string)
                    .unwrap_or_else(|| format!("effect {i}"));
                line(name, v)
            })
            .collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block(p: u32, n: u32) -> compress::Block {
        compress::Block {
            p,
            n,
            ..Default::default()
        }
    }

    #[test]
    fn legend_bins_cover_range_and_use_palette() {
        let l = Legend::new(1, 20);
        assert_eq!(l.bins(), 7); // width 3: 1–3, 4–6, … 19–21
        assert_eq!(l.bin(1), 0);
        assert_eq!(l.bin(3), 0);
        assert_eq!(l.bin(4), 1);
        assert_eq!(l.bin(20), 6);
        assert_eq!(l.bin_label(0), "1–3");
        let one = Legend::new(5, 5);
        assert_eq!(one.bins(), 1);
        assert_eq!(one.bin_label(0), "5");
        assert_eq!(one.color(5), PALETTE[0]);
        let small = Legend::new(0, 3);
        assert_eq!(small.bins(), 4);
        assert_eq!(small.color(3), PALETTE[3]);
    }

    #[test]
    fn size_histogram_buckets_by_side() {
        let bars = size_histogram(&[block(16, 1), block(16, 2), block(64, 3), block(60, 1)]);
        assert_eq!(bars.len(), 2);
        assert_eq!((bars[0].side, bars[0].blocks), (4, 2));
        assert_eq!((bars[1].side, bars[1].blocks), (8, 2));
        assert!((bars[0].pixel_fraction - 32.0 / 156.0).abs() < 1e-12);
    }

    #[test]
    fn slope_of_power_law_is_recovered() {
        // n = 2 · p^0.25 exactly on p = 16, 256, 4096.
        let bl = [block(16, 4), block(256, 8), block(4096, 16), block(256, 8)];
        let s = dim_slope(&bl).expect("three areas");
        assert!((s - 0.25).abs() < 1e-12, "slope {s}");
        assert_eq!(dim_slope(&[block(16, 4)]), None);
        assert_eq!(dim_slope(&[block(16, 4), block(16, 8)]), None);
        let d = dims_by_area(&bl);
        assert_eq!(d.len(), 3);
        assert_eq!((d[1].area, d[1].mean_n), (256, 8.0));
        let fallback = dim_series(&serde_json::Value::Null, &bl);
        assert_eq!(fallback.len(), 1);
        assert_eq!(fallback[0].points.len(), 3);
        assert!(!fallback[0].connect);
    }

    #[test]
    fn measured_curves_come_from_meta() {
        let meta = serde_json::json!({"dimensionality": [{
            "centre": [10, 20],
            "energy": 0.9995,
            "curve": {"points": [{"size": 2.0, "area": 4, "n": 3}, {"size": 4.0, "area": 16, "n": 6}],
                      "slope": 0.5}
        }]});
        let s = dim_series(&meta, &[block(16, 4)]);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].label, "raw T at (10, 20)");
        assert_eq!(s[0].points, vec![(4.0, 3.0), (16.0, 6.0)]);
        assert_eq!((s[0].slope, s[0].connect), (Some(0.5), true));
    }

    #[test]
    fn effects_read_from_object_or_array() {
        let m: serde_json::Value = serde_json::json!({
            "plan": "shadows on",
            "effects": {"shadows": {"on": true, "reason": "occluders", "seconds": 1.5, "rays": 7}}
        });
        let e = effects(&m);
        assert_eq!(e.len(), 1);
        assert_eq!(e[0].name, "shadows");
        assert_eq!(
            (e[0].on, e[0].seconds, e[0].rays),
            (Some(true), Some(1.5), Some(7))
        );
        assert_eq!(plan_text(&m).as_deref(), Some("shadows on"));
        let a: serde_json::Value = serde_json::json!({
            "plan": {"bounces": 0, "glossy": {"forced": true, "reason": "asked"}},
            "effects": [{"name": "glossy", "on": false}]
        });
        let e = effects(&a);
        assert_eq!((e[0].name.as_str(), e[0].on), ("glossy", Some(false)));
        assert_eq!((e[0].forced, e[0].reason.as_str()), (Some(true), "asked"));
        assert_eq!(plan_text(&a).as_deref(), Some("bounces = 0"));
        assert_eq!(plan_text(&serde_json::json!({})), None);
    }
}
