//! Drawings with egui's painter: block boundaries over the image coloured by `n_i`, their
//! legend, the histogram of block sizes, the dimensionality-versus-area plot and the sun dial.

use eframe::egui::{self, Color32, Pos2, Rect, Stroke, pos2, vec2};

use super::light::LightState;
use super::stats::{DimSeries, Legend, SizeBar};

/// Width of a block boundary in physical pixels.
const LINE_PX: f32 = 2.0;

fn color(c: [u8; 3]) -> Color32 {
    Color32::from_rgb(c[0], c[1], c[2])
}

/// The block boundaries as an image of `size = [w, h]` physical pixels covering the whole
/// model image: each block's rectangle outline, [`LINE_PX`] wide and inside the block (so
/// neighbours do not paint over each other), in the legend colour of its `n_i`; transparent
/// elsewhere. Drawn as one texture at 1:1, so every line pixel has the exact palette colour and
/// thousands of blocks cost one quad.
pub(crate) fn rasterize_blocks(
    size: [usize; 2],
    model_size: [u32; 2],
    blocks: &[compress::Block],
    legend: &Legend,
) -> egui::ColorImage {
    let [w, h] = size;
    let mut image = egui::ColorImage::filled(size, Color32::TRANSPARENT);
    let sx = w as f64 / model_size[0].max(1) as f64;
    let sy = h as f64 / model_size[1].max(1) as f64;
    let t = LINE_PX as usize;
    for b in blocks.iter().filter(|b| b.w > 0 && b.h > 0) {
        let c = color(legend.color(b.n));
        let x0 = ((b.x0 as f64 * sx).round() as usize).min(w);
        let y0 = ((b.y0 as f64 * sy).round() as usize).min(h);
        let x1 = (((b.x0 + b.w) as f64 * sx).round() as usize).min(w);
        let y1 = (((b.y0 + b.h) as f64 * sy).round() as usize).min(h);
        if x1 <= x0 || y1 <= y0 {
            continue;
        }
        let (tx, ty) = (t.min((x1 - x0).div_ceil(2)), t.min((y1 - y0).div_ceil(2)));
        for y in y0..y1 {
            let row = &mut image.pixels[y * w..(y + 1) * w];
            if y < y0 + ty || y >= y1 - ty {
                row[x0..x1].fill(c);
            } else {
                row[x0..x0 + tx].fill(c);
                row[x1 - tx..x1].fill(c);
            }
        }
    }
    image
}

/// The overlay texture of one model at one on-screen size.
pub(crate) struct OverlayTexture {
    size: [usize; 2],
    texture: egui::TextureHandle,
}

/// Draws the block overlay over `image` (the screen rectangle of the whole model image),
/// re-rasterizing it only when the image's size in physical pixels changed.
pub(crate) fn draw_blocks(
    ui: &egui::Ui,
    painter: &egui::Painter,
    image: Rect,
    stats: &super::stats::ModelStats,
    blocks: &[compress::Block],
    cache: &mut Option<OverlayTexture>,
) {
    let ppp = ui.ctx().pixels_per_point();
    let size = [
        (image.width() * ppp).round().max(1.0) as usize,
        (image.height() * ppp).round().max(1.0) as usize,
    ];
    if cache.as_ref().is_none_or(|c| c.size != size) {
        let img = rasterize_blocks(size, [stats.width, stats.height], blocks, &stats.legend);
        let texture = ui
            .ctx()
            .load_texture("block-overlay", img, egui::TextureOptions::NEAREST);
        *cache = Some(OverlayTexture { size, texture });
    }
    if let Some(c) = cache {
        painter.image(
            c.texture.id(),
            image,
            Rect::from_min_max(pos2(0.0, 0.0), pos2(1.0, 1.0)),
            Color32::WHITE,
        );
    }
}

/// The `n_i` colour legend, one swatch per bin.
pub(crate) fn legend(ui: &mut egui::Ui, legend: &Legend) {
    ui.weak("colour = n_i, the block's local bases");
    ui.horizontal_wrapped(|ui| {
        for k in 0..legend.bins() {
            let (rect, _) = ui.allocate_exact_size(vec2(14.0, 14.0), egui::Sense::hover());
            ui.painter()
                .rect_filled(rect, 2.0, color(super::stats::PALETTE[k]));
            ui.small(legend.bin_label(k));
        }
    });
}

/// Axes frame for a small plot; returns the inner drawing rectangle.
fn plot_frame(ui: &mut egui::Ui, height: f32) -> (egui::Painter, Rect) {
    let width = ui.available_width().clamp(120.0, 320.0);
    let (rect, _) = ui.allocate_exact_size(vec2(width, height), egui::Sense::hover());
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 2.0, ui.visuals().extreme_bg_color);
    let inner = Rect::from_min_max(rect.min + vec2(30.0, 6.0), rect.max - vec2(6.0, 16.0));
    let axis = Stroke::new(1.0, ui.visuals().weak_text_color());
    painter.line_segment([inner.left_bottom(), inner.right_bottom()], axis);
    painter.line_segment([inner.left_bottom(), inner.left_top()], axis);
    (painter, inner)
}

/// Histogram of block sizes: bars of block counts (left axis), dots of pixel share.
pub(crate) fn size_histogram(ui: &mut egui::Ui, bars: &[SizeBar]) {
    if bars.is_empty() {
        ui.weak("no blocks");
        return;
    }
    let (painter, inner) = plot_frame(ui, 100.0);
    let text = ui.visuals().text_color();
    let font = egui::FontId::proportional(10.0);
    let max = bars.iter().map(|b| b.blocks).max().unwrap_or(1).max(1) as f32;
    let slot = inner.width() / bars.len() as f32;
    for (i, b) in bars.iter().enumerate() {
        let x = inner.min.x + slot * i as f32;
        let h = inner.height() * b.blocks as f32 / max;
        let bar = Rect::from_min_max(
            pos2(x + slot * 0.15, inner.max.y - h),
            pos2(x + slot * 0.85, inner.max.y),
        );
        painter.rect_filled(bar, 1.0, Color32::from_rgb(90, 140, 220));
        let share = inner.max.y - inner.height() * b.pixel_fraction as f32;
        painter.circle_filled(
            pos2(x + slot * 0.5, share),
            2.5,
            Color32::from_rgb(240, 170, 60),
        );
        painter.text(
            pos2(x + slot * 0.5, inner.max.y + 1.0),
            egui::Align2::CENTER_TOP,
            format!("{}", b.side),
            font.clone(),
            text,
        );
    }
    painter.text(
        inner.left_top() - vec2(3.0, 0.0),
        egui::Align2::RIGHT_TOP,
        format!("{}", max as usize),
        font,
        text,
    );
    ui.weak("bars: blocks per side (px); dots: share of pixels");
}

/// Colours of the dimensionality series.
const SERIES: [Color32; 3] = [
    Color32::from_rgb(120, 200, 140),
    Color32::from_rgb(240, 170, 60),
    Color32::from_rgb(150, 160, 255),
];

/// `log₂ n` against `log₂ p` for each series, with its fitted slope.
pub(crate) fn dim_plot(ui: &mut egui::Ui, series: &[DimSeries]) {
    let log = |s: &DimSeries| -> Vec<(f32, f32)> {
        s.points
            .iter()
            .filter(|p| p.0 > 0.0 && p.1 > 0.0)
            .map(|p| ((p.0 as f32).log2(), (p.1 as f32).log2()))
            .collect()
    };
    let all: Vec<Vec<(f32, f32)>> = series.iter().map(log).collect();
    if all.iter().all(Vec::is_empty) {
        ui.weak("no dimensionality data");
        return;
    }
    let (painter, inner) = plot_frame(ui, 100.0);
    let text = ui.visuals().text_color();
    let font = egui::FontId::proportional(10.0);
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, 0.0f32, f32::MIN);
    for &(x, y) in all.iter().flatten() {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let (x1, y1) = (x1.max(x0 + 1.0), y1.max(y0 + 1.0));
    let map = |x: f32, y: f32| -> Pos2 {
        pos2(
            inner.min.x + (x - x0) / (x1 - x0) * inner.width(),
            inner.max.y - (y - y0) / (y1 - y0) * inner.height(),
        )
    };
    for (k, (s, pts)) in series.iter().zip(&all).enumerate() {
        let c = SERIES[k % SERIES.len()];
        if pts.is_empty() {
            continue;
        }
        if s.connect {
            let line: Vec<Pos2> = pts.iter().map(|&(x, y)| map(x, y)).collect();
            painter.add(egui::Shape::line(line, Stroke::new(1.0, c)));
        }
        for &(x, y) in pts {
            painter.circle_filled(map(x, y), 2.5, c);
        }
        if let Some(slope) = s.slope {
            // The least-squares line passes through the mean of the points.
            let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
            let (mx, my) = (mx / pts.len() as f32, my / pts.len() as f32);
            let fit = |x: f32| my + slope as f32 * (x - mx);
            let (a, b) = (pts[0].0, pts[pts.len() - 1].0);
            let (a, b) = if s.connect { (a, b) } else { (x0, x1) };
            painter.add(egui::Shape::dashed_line(
                &[map(a, fit(a)), map(b, fit(b))],
                Stroke::new(1.0, c),
                4.0,
                3.0,
            ));
        }
    }
    painter.text(
        pos2(inner.center().x, inner.max.y + 1.0),
        egui::Align2::CENTER_TOP,
        format!("log₂ p  {x0:.0} … {x1:.0}"),
        font.clone(),
        text,
    );
    painter.text(
        inner.left_top() - vec2(3.0, 0.0),
        egui::Align2::RIGHT_TOP,
        format!("{y1:.0}"),
        font,
        text,
    );
    for (k, s) in series.iter().enumerate() {
        let slope = s
            .slope
            .map_or("slope –".to_string(), |v| format!("slope {v:.2}"));
        ui.colored_label(SERIES[k % SERIES.len()], format!("{}: {slope}", s.label));
    }
    ui.weak("slope of log n on log p: 1 = no locality, 0 = constant");
}

/// A top-down dial of the sky: the circle is the horizon, the centre the zenith; the dot is
/// the sun as the environment's yaw has turned it.
pub(crate) fn sun_dial(
    ui: &mut egui::Ui,
    elevation_deg: f32,
    azimuth_deg: f32,
    light: &LightState,
) {
    let (rect, _) = ui.allocate_exact_size(vec2(90.0, 90.0), egui::Sense::hover());
    let painter = ui.painter_at(rect);
    let c = rect.center();
    let r = rect.width() * 0.45;
    painter.circle_stroke(c, r, Stroke::new(1.0, ui.visuals().weak_text_color()));
    let font = egui::FontId::proportional(9.0);
    let text = ui.visuals().weak_text_color();
    // Screen up = −Z (azimuth 0), right = +X (azimuth 90).
    painter.text(
        c - vec2(0.0, r),
        egui::Align2::CENTER_TOP,
        "−Z",
        font.clone(),
        text,
    );
    painter.text(
        c + vec2(r, 0.0),
        egui::Align2::RIGHT_CENTER,
        "+X",
        font,
        text,
    );
    let dir = super::light::sun_direction(elevation_deg, azimuth_deg, light);
    let horiz = (dir[0] * dir[0] + dir[2] * dir[2]).sqrt();
    let elev = dir[1].atan2(horiz).to_degrees();
    let rho = r * (90.0 - elev).clamp(0.0, 100.0) / 90.0;
    let scale = if horiz > 1e-6 { rho / horiz } else { 0.0 };
    let p = c + vec2(dir[0] * scale, dir[2] * scale);
    painter.circle_filled(p, 5.0, Color32::from_rgb(255, 210, 60));
    ui.weak(format!("sun after rotation: {elev:.0}° above the horizon"));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block(x0: u32, y0: u32, w: u32, h: u32, n: u32) -> compress::Block {
        compress::Block {
            x0,
            y0,
            w,
            h,
            p: w * h,
            n,
            ..Default::default()
        }
    }

    #[test]
    fn outlines_are_inside_each_block_in_its_colour() {
        // Two 2×2 blocks side by side in a 4×2 model, drawn at 4 screen pixels per pixel.
        let legend = Legend::new(1, 8);
        let blocks = [block(0, 0, 2, 2, 1), block(2, 0, 2, 2, 8)];
        let img = rasterize_blocks([16, 8], [4, 2], &blocks, &legend);
        let at = |x: usize, y: usize| img.pixels[y * 16 + x];
        let (a, b) = (color(legend.color(1)), color(legend.color(8)));
        assert_ne!(a, b);
        for y in 0..8 {
            assert_eq!(at(0, y), a);
            assert_eq!(at(7, y), a, "right edge of the left block, row {y}");
            assert_eq!(at(8, y), b, "left edge of the right block, row {y}");
            assert_eq!(at(15, y), b);
        }
        for x in 0..16 {
            assert_eq!(at(x, 1), if x < 8 { a } else { b });
            assert_eq!(at(x, 6), if x < 8 { a } else { b });
        }
        // Interiors stay transparent.
        assert_eq!(at(3, 3), Color32::TRANSPARENT);
        assert_eq!(at(12, 4), Color32::TRANSPARENT);
        assert_eq!(at(2, 2), Color32::TRANSPARENT);
        // An empty block draws nothing and nothing breaks at the image edge.
        let img = rasterize_blocks([3, 3], [4, 2], &[block(3, 1, 0, 1, 1)], &legend);
        assert!(img.pixels.iter().all(|&p| p == Color32::TRANSPARENT));
    }
}
