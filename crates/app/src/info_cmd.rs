//! `relight info`: what a model holds and what it costs.

use anyhow::Context;
use serde_json::{Value, json};

use crate::cli::InfoArgs;

pub(crate) fn run(args: &InfoArgs) -> anyhow::Result<()> {
    let bytes = std::fs::metadata(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?
        .len();
    let model = compress::Model::read(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?;
    let mut summary = summary(&model, None);
    summary["bytes"] = json!(bytes);
    if args.json {
        crate::stdout::print(&serde_json::to_string_pretty(&summary)?)
    } else {
        crate::stdout::print(&format!("{}\n{}", args.model.display(), describe(&model)))
    }
}

fn meta(model: &compress::Model) -> Value {
    serde_json::from_str(&model.meta_json).unwrap_or(Value::Null)
}

/// The docs/design.md §9 summary keys of a model (`bake --json`, `info --json`).
pub(crate) fn summary(model: &compress::Model, total_seconds: Option<f64>) -> Value {
    let meta = meta(model);
    let report = &meta["report"];
    let mut seconds = report["seconds"].clone();
    if !seconds.is_object() {
        seconds = json!({});
    }
    if let Some(t) = total_seconds {
        seconds["total"] = json!(t);
    }
    if let Some(b) = meta["seconds"]["bake_and_compress"].as_f64() {
        seconds["bake"] = json!(b);
    }
    let mut effects = serde_json::Map::new();
    if let Some(list) = meta["effects"].as_array() {
        for e in list {
            if let Some(name) = e["name"].as_str() {
                effects.insert(
                    name.to_string(),
                    json!({ "on": e["on"], "reason": e["reason"], "seconds": e["seconds"], "rays": e["rays"] }),
                );
            }
        }
    }
    json!({
        "width": model.width,
        "height": model.height,
        "cube": model.cube,
        "lights": model.lights(),
        "N": model.n_global,
        "method": model.method,
        "tolerance": model.tolerance,
        "blocks": model.blocks.len(),
        "active_pixels": model.active_pixels(),
        "cost_per_pixel": model.cost_per_pixel(),
        "cost_total": model.cost_total(),
        "rel_error": model.error.rel_error,
        "image_error": model.accuracy,
        "global_loss": model.error.global_loss / model.error.norm_t.max(f64::MIN_POSITIVE),
        "global_pca_cost_per_pixel": model.n_global,
        "dense_cost_per_pixel": model.lights(),
        "bytes": model.to_bytes().len(),
        "seconds": seconds,
        "rays": meta["rays"],
        "effects": effects,
        "scene": meta["scene"],
        "mu": report["estimate"]["mu"],
        "p_star": report["estimate"]["p_star"],
        "p_opt": report["estimate"]["p_opt"],
        "sample_rows": report["sample_rows"],
        "sample_retries": report["sample_retries"],
        "n_by_sample": report["n_by_sample"],
        "flops": report["flops"],
        "second_pass": report["second_pass"],
    })
}

/// Where a compression's time went (its report's `seconds`, as `relight bake --json` gives
/// them), or `None` for a model written without them: the global basis's stages summed over
/// the sample sizes it fitted, then the μ estimate and the pass over the tiles as wall times,
/// that pass's parts summed over threads. The rows are traced inside the compression (the
/// sample's while the basis is fitted, the rest in the tile pass), so "sample rows" and the
/// tile pass's "rows" are the bake's time.
fn time_split(report: &Value) -> Option<String> {
    let t = &report["seconds"];
    let g = &t["global_basis_split"];
    let f = |v: &Value| v.as_f64();
    let sizes = report["n_by_sample"].as_array().map_or(0, Vec::len);
    let mut s = format!(
        "\ntime: sample rows {:.1} s, Gram {:.1} s, subspace iteration {:.1} s, choosing N {:.1} s \
         ({sizes} sample size{}), μ estimate {:.1} s",
        f(&g["rows"])?,
        f(&g["gram"])?,
        f(&g["eigen"])?,
        f(&g["choose"])?,
        if sizes == 1 { "" } else { "s" },
        f(&t["mu_estimate"])?,
    );
    let tiles = f(&t["tiles"])?;
    if tiles > 0.0 {
        s.push_str(&format!(
            ", tile pass {tiles:.1} s (its rows {:.1}, projection {:.1}, blocks {:.1} thread-s)",
            f(&t["rows"])?,
            f(&t["projection"])?,
            f(&t["blocks"])?,
        ));
    }
    let clustering = f(&t["clustering"])?;
    if clustering > 0.0 {
        s.push_str(&format!(", clustering {clustering:.1} s"));
    }
    s.push_str(&format!(", total {:.1} s", f(&t["total"])?));
    Some(s)
}

/// Human-readable description of a model.
/// The image accuracy a model was built to, or why it has none.
fn image_line(model: &compress::Model) -> String {
    match &model.accuracy {
        Some(a) => format!(
            "image error under {} probe lights: worst {:.4} ({}), median {:.4}",
            a.probes, a.worst, a.worst_probe, a.median
        ),
        None => format!(
            "image error: not measured (method {} bounds ‖T − T̃‖; `render --reference` measures it)",
            model.method
        ),
    }
}

pub(crate) fn describe(model: &compress::Model) -> String {
    let meta = meta(model);
    let p = model.active_pixels();
    let n_max = model.blocks.iter().map(|b| b.n).max().unwrap_or(0);
    let mean_n = if model.blocks.is_empty() {
        0.0
    } else {
        model.blocks.iter().map(|b| b.n as f64).sum::<f64>() / model.blocks.len() as f64
    };
    let cost = model.cost_per_pixel();
    let savings = if cost > 0.0 {
        format!(
            "{:.1}× less than global PCA (N), {:.1}× less than dense T·L (l)",
            model.n_global as f64 / cost,
            model.lights() as f64 / cost
        )
    } else {
        "the tolerance lets the model drop all of T, so every pixel renders black".to_string()
    };
    let mut s = format!(
        "image {}×{} ({} surface pixels), cubemap R = {} (l = {}), method {}, tolerance {}\n\
         global basis N = {}; {} blocks, n mean {:.1}, max {}\n\
         cost {:.1} multiply-adds per pixel ({:.3e} per frame): {savings}\n\
         {}\n\
         achieved relative error ‖T − T̃‖/‖T‖ = {:.4}",
        model.width,
        model.height,
        p,
        model.cube,
        model.lights(),
        model.method,
        model.tolerance,
        model.n_global,
        model.blocks.len(),
        mean_n,
        n_max,
        cost,
        model.cost_total() as f64,
        image_line(model),
        model.error.rel_error,
    );
    let est = &meta["report"]["estimate"];
    if let (Some(mu), Some(slope)) = (est["mu"].as_f64(), est["slope"].as_f64()) {
        let px = |v: &Value| {
            v.as_f64().map_or("—".to_string(), |p| {
                format!("{p:.0} px (≈ {:.0}²)", p.sqrt())
            })
        };
        s.push_str(&format!(
            "\n§5.1 estimate: slope {slope:.3}, μ = {mu:.3}; best fixed block {} (cost model \
             minimum), eq. 27 p* = {} (a split stops paying); CPCA clusters ≈ {}",
            px(&est["p_opt"]),
            px(&est["p_star"]),
            est["predicted_clusters"]
                .as_u64()
                .map_or("—".to_string(), |k| k.to_string()),
        ));
    }
    if let Some(t) = time_split(&meta["report"]) {
        s.push_str(&t);
    }
    s.push_str("\neffect plan (what the scene calls for, and what it cost to bake):");
    if let Some(list) = meta["effects"].as_array() {
        for e in list {
            s.push_str(&format!(
                "\n  {:<16} {:<3} {:>8.2} s {:>12} rays  {}",
                e["name"].as_str().unwrap_or("?"),
                if e["on"].as_bool().unwrap_or(false) {
                    "on"
                } else {
                    "off"
                },
                e["seconds"].as_f64().unwrap_or(0.0),
                e["rays"].as_u64().unwrap_or(0),
                e["reason"].as_str().unwrap_or(""),
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The time line gives every stage of a report's `seconds`, the tile pass only where one
    /// ran and the clustering only where it did; a model written without them has no line.
    #[test]
    fn the_time_line_gives_each_stage_or_nothing() {
        let report = json!({
            "n_by_sample": [[4096, 457], [16384, 698], [32768, 734]],
            "seconds": {
                "global_basis_split": { "rows": 8.04, "gram": 1.42, "eigen": 2.81, "choose": 0.4 },
                "mu_estimate": 0.52, "tiles": 5.6, "rows": 4.8, "projection": 3.1,
                "blocks": 3.7, "clustering": 0.0, "total": 19.04,
            },
        });
        let line = time_split(&report).expect("a report with seconds");
        assert_eq!(
            line,
            "\ntime: sample rows 8.0 s, Gram 1.4 s, subspace iteration 2.8 s, choosing N 0.4 s \
             (3 sample sizes), μ estimate 0.5 s, tile pass 5.6 s (its rows 4.8, projection 3.1, \
             blocks 3.7 thread-s), total 19.0 s"
        );
        let mut cpca = report.clone();
        cpca["seconds"]["tiles"] = json!(0.0);
        cpca["seconds"]["clustering"] = json!(0.26);
        cpca["n_by_sample"] = json!([[512, 40]]);
        let line = time_split(&cpca).expect("a report with seconds");
        assert!(line.contains("(1 sample size), μ estimate 0.5 s, clustering 0.3 s, total"));
        assert!(!line.contains("tile pass"), "{line}");
        assert_eq!(time_split(&json!({})), None);
        let mut partial = report;
        partial["seconds"]["global_basis_split"] = json!({});
        assert_eq!(time_split(&partial), None);
    }
}
