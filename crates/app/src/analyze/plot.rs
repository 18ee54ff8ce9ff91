//! Small PNG plots (plotters' bitmap backend, text in egui's bundled Ubuntu font) and the CSV
//! written beside each.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::prelude::*;

const WIDTH: u32 = 720;
const HEIGHT: u32 = 460;
const FONT: &str = "ubuntu";

const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Kind {
    /// A polyline.
    Line,
    /// A dashed-looking thin polyline (drawn thinner), for predictions.
    Thin,
    /// Markers only.
    Points,
    /// A polyline with markers.
    LinePoints,
    /// A vertical marker line at the first point's x (its y is ignored).
    VLine,
}

/// One named series.
#[derive(Clone, Debug)]
pub(crate) struct Series {
    pub(crate) name: String,
    pub(crate) points: Vec<(f64, f64)>,
    pub(crate) kind: Kind,
    /// Palette index; `None` draws black.
    pub(crate) colour: Option<usize>,
}

impl Series {
    pub(crate) fn new(name: impl Into<String>, points: Vec<(f64, f64)>, kind: Kind) -> Self {
        Series {
            name: name.into(),
            points,
            kind,
            colour: None,
        }
    }
    pub(crate) fn colour(mut self, c: usize) -> Self {
        self.colour = Some(c);
        self
    }
}

/// A 2-D plot with optional log axes.
#[derive(Default)]
pub(crate) struct Plot {
    pub(crate) title: String,
    pub(crate) x_label: String,
    pub(crate) y_label: String,
    pub(crate) log_x: bool,
    pub(crate) log_y: bool,
    pub(crate) series: Vec<Series>,
    /// Where the legend goes (default upper right).
    pub(crate) legend: Option<SeriesLabelPosition>,
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped with egui; a failure only loses text.
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(0.01..10000.0).contains(&a) {
        let s = format!("{v:.1e}");
        s.replace(".0e", "e")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        let s = format!("{v:.2}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// `v` rounded to two significant digits: the tick labels of a log axis sit at powers of
/// 10^(1/k), which print as 31.62 or 158.5 otherwise.
fn two_digits(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powf(v.abs().log10().floor() - 1.0);
    (v / scale).round() * scale
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo { 0.05 * (hi - lo) } else { 0.5 };
    (lo - pad, hi + pad)
}

impl Plot {
    /// Draws the plot into a PNG at `path`.
    pub(crate) fn save(&self, path: &Path) -> anyhow::Result<()> {
        register_font();
        let tx = |x: f64| if self.log_x { x.log10() } else { x };
        let ty = |y: f64| if self.log_y { y.log10() } else { y };
        let ok = |x: f64, y: f64| {
            x.is_finite()
                && y.is_finite()
                && (!self.log_x || x > 0.0)
                && (!self.log_y || y > 0.0 || y.is_nan())
        };
        let series: Vec<(Series, Vec<(f64, f64)>)> = self
            .series
            .iter()
            .map(|s| {
                let pts = s
                    .points
                    .iter()
                    .filter(|&&(x, y)| {
                        if s.kind == Kind::VLine {
                            x.is_finite() && (!self.log_x || x > 0.0)
                        } else {
                            ok(x, y)
                        }
                    })
                    .map(|&(x, y)| (tx(x), if s.kind == Kind::VLine { 0.0 } else { ty(y) }))
                    .collect();
                (s.clone(), pts)
            })
            .collect();
        let (x0, x1) = range(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)));
        let (y0, y1) = range(
            series
                .iter()
                .filter(|(s, _)| s.kind != Kind::VLine)
                .flat_map(|(_, p)| p.iter().map(|q| q.1)),
        );

        let mut buf = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
        {
            let pe = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
            let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| pe(&e))?;
            let mut chart = ChartBuilder::on(&root)
                .caption(&self.title, (FONT, 20))
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(64)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| pe(&e))?;
            let (lx, ly) = (self.log_x, self.log_y);
            let fx = move |v: &f64| fmt_num(if lx { two_digits(10f64.powf(*v)) } else { *v });
            let fy = move |v: &f64| fmt_num(if ly { two_digits(10f64.powf(*v)) } else { *v });
            let xd = if lx {
                format!("{} (log)", self.x_label)
            } else {
                self.x_label.clone()
            };
            let yd = if ly {
                format!("{} (log)", self.y_label)
            } else {
                self.y_label.clone()
            };
            chart
                .configure_mesh()
                .x_desc(xd)
                .y_desc(yd)
                .x_label_formatter(&fx)
                .y_label_formatter(&fy)
                .label_style((FONT, 13))
                .axis_desc_style((FONT, 15))
                .light_line_style(TRANSPARENT)
                .bold_line_style(RGBColor(225, 225, 225))
                .draw()
                .map_err(|e| pe(&e))?;
            for (s, pts) in &series {
                if pts.is_empty() {
                    continue;
                }
                let c = s.colour.map_or(BLACK, |i| PALETTE[i % PALETTE.len()]);
                let legend_line = move |(x, y): (i32, i32)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                };
                let anno = match s.kind {
                    Kind::Line | Kind::Thin => chart
                        .draw_series(LineSeries::new(
                            pts.clone(),
                            c.stroke_width(if s.kind == Kind::Line { 2 } else { 1 }),
                        ))
                        .map_err(|e| pe(&e))?,
                    Kind::Points => chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
                        .map_err(|e| pe(&e))?,
                    Kind::LinePoints => {
                        chart
                            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                            .map_err(|e| pe(&e))?;
                        chart
                            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                            .map_err(|e| pe(&e))?
                    }
                    Kind::VLine => {
                        let x = pts[0].0;
                        chart
                            .draw_series(LineSeries::new(vec![(x, y0), (x, y1)], c.stroke_width(1)))
                            .map_err(|e| pe(&e))?
                    }
                };
                if !s.name.is_empty() {
                    anno.label(s.name.clone()).legend(legend_line);
                }
            }
            chart
                .configure_series_labels()
                .position(
                    self.legend
                        .clone()
                        .unwrap_or(SeriesLabelPosition::UpperRight),
                )
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .label_font((FONT, 13))
                .draw()
                .map_err(|e| pe(&e))?;
            root.present().map_err(|e| pe(&e))?;
        }
        let rgba: Vec<u8> = buf
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        render::save_png(path, WIDTH, HEIGHT, &rgba)
            .with_context(|| format!("writing {}", path.display()))
    }
}

/// Writes a CSV (header row, then `rows`; fields must not contain commas).
pub(crate) fn write_csv(path: &Path, header: &[&str], rows: &[Vec<String>]) -> anyhow::Result<()> {
    let mut s = header.join(",");
    s.push('\n');
    for r in rows {
        s.push_str(&r.join(","));
        s.push('\n');
    }
    Ok(compress::atomic::write_bytes(path, s.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_format_compactly() {
        assert_eq!(fmt_num(0.0), "0");
        assert_eq!(fmt_num(2.5), "2.5");
        assert_eq!(fmt_num(150.0), "150");
        assert_eq!(fmt_num(0.05), "0.05");
        assert_eq!(fmt_num(1e-5), "1e-5");
        assert_eq!(fmt_num(2.5e-3), "2.5e-3");
        // Log-axis ticks at 10^1.5, 10^2.2, 10^3.5, 10^-1.5.
        assert_eq!(fmt_num(two_digits(10f64.powf(1.5))), "32");
        assert_eq!(fmt_num(two_digits(10f64.powf(2.2))), "160");
        assert_eq!(fmt_num(two_digits(10f64.powf(3.5))), "3200");
        assert_eq!(fmt_num(two_digits(10f64.powf(-1.5))), "0.032");
        assert_eq!(fmt_num(two_digits(2.5e5)), "2.5e5");
    }
}
