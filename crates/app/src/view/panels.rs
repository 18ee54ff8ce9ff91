//! The panels around the image: file bar, light controls and environment picker (left), cost
//! and effect plan (right), subdivision (below).

use eframe::egui;

use super::app::ViewerApp;
use super::dialog::BakeDialog;
use super::jobs::SceneRef;
use super::light::EnvChoice;

/// A number with thousands grouped by thin spaces: `12 345 678`.
pub(crate) fn grouped(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::with_capacity(s.len() + s.len() / 3);
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push('\u{2009}');
        }
        out.push(c);
    }
    out
}

pub(crate) fn combo(ui: &mut egui::Ui, label: &str, value: &mut String, choices: &[&str]) {
    egui::ComboBox::from_label(label)
        .selected_text(value.as_str())
        .show_ui(ui, |ui| {
            for c in choices {
                ui.selectable_value(value, (*c).to_string(), *c);
            }
        });
}

impl ViewerApp {
    /// File bar: open a model or scene by path, re-bake, overlay switch, job progress.
    pub(crate) fn top_bar(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        egui::Panel::top("files").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.label("Model or scene:");
                let edit = ui.add(
                    egui::TextEdit::singleline(&mut self.open_text)
                        .hint_text("path to .relight / .gltf / .glb")
                        .desired_width(320.0),
                );
                let enter = edit.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
                if (ui.button("Open").clicked() || enter) && !self.open_text.trim().is_empty() {
                    let path = std::path::PathBuf::from(self.open_text.trim());
                    self.open_path(&ctx, &path);
                }
                if ui.button("Bake default scene…").clicked() {
                    let req = self.default_request(SceneRef::Default);
                    self.bake_dialog = Some(BakeDialog::from_request(&req));
                }
                ui.separator();
                ui.checkbox(&mut self.show_overlay, "Subdivision overlay");
            });
            if let Some(job) = &self.model_job {
                let p = job.progress();
                ui.horizontal(|ui| {
                    ui.label(format!(
                        "{}: {} ({:.0} s)",
                        job.title,
                        p.stage,
                        p.started.elapsed().as_secs_f64()
                    ));
                    let bar = match p.fraction() {
                        Some(f) => egui::ProgressBar::new(f)
                            .text(format!("{}/{}", p.done, p.total))
                            .show_percentage(),
                        None => egui::ProgressBar::new(0.0).animate(true),
                    };
                    ui.add(bar.desired_width(320.0));
                });
            }
            let mut dismiss = None;
            for (i, e) in self.errors.iter().enumerate() {
                ui.horizontal(|ui| {
                    ui.colored_label(egui::Color32::from_rgb(255, 110, 100), format!("⚠ {e}"));
                    if ui.small_button("dismiss").clicked() {
                        dismiss = Some(i);
                    }
                });
            }
            if let Some(i) = dismiss {
                self.errors.remove(i);
            }
        });
    }

    /// Light controls: rotation, auto-rotate, exposure, tone map, accuracy, environment.
    pub(crate) fn light_panel(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        ui.heading("Light");
        ui.add(egui::Slider::new(&mut self.light.yaw_deg, -180.0..=180.0).text("yaw °"));
        ui.add(egui::Slider::new(&mut self.light.pitch_deg, -90.0..=90.0).text("pitch °"));
        ui.add(egui::Slider::new(&mut self.light.roll_deg, -180.0..=180.0).text("roll °"));
        ui.horizontal(|ui| {
            ui.checkbox(&mut self.light.auto_rotate, "auto-rotate");
            ui.add(
                egui::DragValue::new(&mut self.light.speed_deg_s)
                    .range(-360.0..=360.0)
                    .suffix(" °/s"),
            );
        });
        if ui.button("reset rotation").clicked() {
            self.light.yaw_deg = 0.0;
            self.light.pitch_deg = 0.0;
            self.light.roll_deg = 0.0;
        }
        ui.weak("Drag in the image to turn the environment.");
        ui.separator();
        ui.add(egui::Slider::new(&mut self.light.exposure_ev, -8.0..=8.0).text("exposure EV"));
        egui::ComboBox::from_label("tone map")
            .selected_text(format!("{:?}", self.light.tonemap))
            .show_ui(ui, |ui| {
                for name in ["aces", "reinhard", "none"] {
                    if let Ok(t) = name.parse::<render::Tonemap>() {
                        ui.selectable_value(&mut self.light.tonemap, t, name);
                    }
                }
            });
        ui.separator();
        ui.heading("Accuracy");
        ui.checkbox(&mut self.light.truncate, "truncate bases at run time");
        ui.add_enabled(
            self.light.truncate,
            egui::Slider::new(&mut self.light.discard, 1e-6..=0.5)
                .logarithmic(true)
                .text("energy dropped")
                .custom_formatter(|v, _| format!("{v:.1e}")),
        );
        ui.weak(
            "Per block, drops the trailing bases whose squared singular values sum to at most \
             this fraction of the block's; cost and frame time follow.",
        );
        ui.separator();
        self.env_picker(ui, &ctx);
    }

    fn env_picker(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        ui.heading("Environment");
        let mut pick = None;
        egui::ComboBox::from_id_salt("env-picker")
            .selected_text(self.env_choice.label())
            .width(220.0)
            .show_ui(ui, |ui| {
                if ui
                    .selectable_label(
                        matches!(self.env_choice, EnvChoice::Sky { .. }),
                        "built-in sky",
                    )
                    .clicked()
                {
                    pick = Some(EnvChoice::Sky {
                        elevation_deg: self.args.light.sun_elevation,
                        azimuth_deg: self.args.light.sun_azimuth,
                    });
                }
                for path in &self.env_maps {
                    let choice = EnvChoice::File(path.clone());
                    let selected = self.env_choice == choice;
                    if ui.selectable_label(selected, choice.label()).clicked() {
                        pick = Some(choice);
                    }
                }
            });
        ui.horizontal(|ui| {
            ui.add(
                egui::TextEdit::singleline(&mut self.env_path_text)
                    .hint_text(".exr / .hdr path")
                    .desired_width(170.0),
            );
            if ui.button("Load").clicked() && !self.env_path_text.trim().is_empty() {
                pick = Some(EnvChoice::File(self.env_path_text.trim().into()));
            }
        });
        if let EnvChoice::Sky {
            elevation_deg,
            azimuth_deg,
        } = self.env_choice
        {
            let (mut el, mut az) = (elevation_deg, azimuth_deg);
            let a = ui.add(egui::Slider::new(&mut el, -10.0..=90.0).text("sun elevation °"));
            let b = ui.add(egui::Slider::new(&mut az, -180.0..=180.0).text("sun azimuth °"));
            super::overlay::sun_dial(ui, el, az, &self.light);
            // A new sky is made when the slider is let go, not on every step of a drag.
            let dragging = a.dragged() || b.dragged();
            let let_go = a.drag_stopped() || b.drag_stopped();
            if let_go || ((a.changed() || b.changed()) && !dragging) {
                pick = Some(EnvChoice::Sky {
                    elevation_deg: el,
                    azimuth_deg: az,
                });
            } else {
                self.env_choice = EnvChoice::Sky {
                    elevation_deg: el,
                    azimuth_deg: az,
                };
            }
        }
        if let Some(job) = &self.env_job {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label(&job.title);
            });
        }
        if let Some(choice) = pick {
            self.start_env(ctx, choice);
        }
    }

    /// The subdivision under the image: overlay legend, block-size histogram, dimensionality
    /// versus patch area.
    pub(crate) fn subdivision_panel(&mut self, ui: &mut egui::Ui) {
        let Some(shown) = &self.shown else {
            return;
        };
        let s = &shown.stats;
        ui.columns(3, |cols| {
            cols[0].strong("Subdivision");
            cols[0].checkbox(&mut self.show_overlay, "overlay block boundaries");
            super::overlay::legend(&mut cols[0], &s.legend);
            cols[1].strong("Block sizes (paper Fig. 9d, e)");
            super::overlay::size_histogram(&mut cols[1], &s.sizes);
            cols[2].strong("Dimensionality n vs patch area p");
            super::overlay::dim_plot(&mut cols[2], &s.dims);
        });
    }

    /// Cost and effect plan of the shown model.
    pub(crate) fn cost_panel(&mut self, ui: &mut egui::Ui) {
        let Some(shown) = &self.shown else {
            ui.heading("Cost");
            ui.label("no model yet");
            return;
        };
        let s = &shown.stats;
        let cpp = self.current_cost_per_pixel().unwrap_or(s.cost_per_pixel);
        let total = self.timing.stats.map_or(s.cost_total, |f| f.cost_total);
        ui.heading("Cost");
        egui::Grid::new("cost-grid")
            .num_columns(2)
            .striped(true)
            .show(ui, |ui| {
                let mut row = |k: &str, v: String| {
                    ui.label(k);
                    ui.monospace(v);
                    ui.end_row();
                };
                row("image", format!("{}×{}", s.width, s.height));
                row("active pixels P", format!("{}", s.active_pixels));
                row("lights l", format!("{}", s.lights));
                row("global bases N", format!("{}", s.n_global));
                row("blocks", format!("{}", s.blocks));
                row("c/p (mult-adds/px)", format!("{cpp:.2}"));
                row("mult-adds/frame", format!("{} per channel", grouped(total)));
                if cpp > 0.0 {
                    let g = s.speedup_global(cpp);
                    row("vs global PCA N/(c/p)", format!("{g:.2}×"));
                    row("vs dense l/(c/p)", format!("{:.1}×", s.speedup_dense(cpp)));
                } else {
                    row("speed-up", "– (no bases)".to_string());
                }
                let t = self.timing;
                if let Some(f) = t.stats {
                    match f.gpu_ms {
                        Some(ms) => row("relight (GPU timestamps)", format!("{ms:.3} ms")),
                        None => row("relight (submit → done)", format!("{:.3} ms", f.wall_ms)),
                    }
                    row("bases used Σk_i", grouped(f.bases_used));
                    // A relight runs only what the change needs (an exposure change re-runs the
                    // tone map alone, the accuracy slider passes 2 and 3): say which.
                    let ran: Vec<&str> = render::STAGES
                        .iter()
                        .zip(f.stages_run)
                        .filter(|(_, r)| *r)
                        .map(|(n, _)| *n)
                        .collect();
                    row(
                        "stages run",
                        if ran.len() == render::STAGES.len() {
                            "all".to_string()
                        } else {
                            ran.join(", ")
                        },
                    );
                }
                row("relight call (UI thread)", format!("{:.3} ms", t.wall_ms));
                row(
                    "frames/s (UI)",
                    self.fps.fps().map_or("–".into(), |f| format!("{f:.1}")),
                );
                row("relight passes", format!("{}", self.relights));
                row("method", format!("{} (ε = {})", s.method, s.tolerance));
                row("achieved error", format!("{:.4}", s.rel_error));
            });
        ui.weak(&shown.origin);
        ui.weak(format!("adapter: {}", self.gpu.adapter));
        ui.separator();
        ui.heading("Effect plan");
        if let Some(plan) = &s.plan {
            ui.add(egui::Label::new(egui::RichText::new(plan).small()).wrap());
        }
        if s.effects.is_empty() {
            ui.weak("the model has no effect report");
        }
        for e in &s.effects {
            let on = match e.on {
                Some(true) => "on",
                Some(false) => "off",
                None => "?",
            };
            let how = match e.forced {
                Some(true) => " (forced)",
                Some(false) => " (auto)",
                None => "",
            };
            let mut cost = String::new();
            if let Some(sec) = e.seconds {
                cost.push_str(&format!("{sec:.2} s"));
            }
            if let Some(r) = e.rays {
                cost.push_str(&format!(", {} rays", grouped(r)));
            }
            ui.label(egui::RichText::new(format!("{}: {on}{how}  {cost}", e.name)).strong());
            if !e.reason.is_empty() {
                ui.weak(&e.reason);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_thousands() {
        assert_eq!(grouped(0), "0");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1000), "1\u{2009}000");
        assert_eq!(grouped(12_345_678), "12\u{2009}345\u{2009}678");
    }
}
