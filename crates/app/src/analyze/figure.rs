//! One figure of the report: its PNG, the CSV beside it, and its caption in the index.

use std::path::Path;

use super::plot::{Plot, write_csv};

/// `(stem, caption)` of every figure written, in the order `index.html` lists them.
pub(crate) type Figures = Vec<(String, String)>;

/// A CSV number: six significant digits in scientific notation.
pub(crate) fn f(v: f64) -> String {
    format!("{v:.6e}")
}

/// Writes `<stem>.png` and `<stem>.csv` into `out` and lists the figure under `caption`.
pub(crate) fn save(
    out: &Path,
    stem: &str,
    caption: &str,
    plot: &Plot,
    header: &[&str],
    rows: &[Vec<String>],
    figures: &mut Figures,
) -> anyhow::Result<()> {
    plot.save(&out.join(format!("{stem}.png")))?;
    write_csv(&out.join(format!("{stem}.csv")), header, rows)?;
    figures.push((stem.to_string(), caption.to_string()));
    Ok(())
}
