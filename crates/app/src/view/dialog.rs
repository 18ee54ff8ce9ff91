//! The bake settings dialog: resolution, cubemap size, tolerance, method and effects of a bake
//! started in the window (a glTF scene, or the default scene again).

use eframe::egui;

use super::app::ViewerApp;
use super::jobs::{BakeRequest, SceneRef};
use super::panels::combo;

const METHODS: [&str; 5] = [
    "adaptive",
    "global",
    "blocks:16",
    "cpca:16",
    "cpca-adaptive",
];
const TOGGLES: [&str; 3] = ["auto", "on", "off"];
const BOUNCES: [&str; 4] = ["auto", "0", "1", "2"];

/// The bake settings dialog (for a glTF, or to re-bake the default scene).
pub(crate) struct BakeDialog {
    pub(crate) scene: SceneRef,
    pub(crate) res: String,
    pub(crate) cube: usize,
    pub(crate) tolerance: f64,
    pub(crate) method: String,
    pub(crate) shadows: String,
    pub(crate) glossy: String,
    pub(crate) bounces: String,
}

impl BakeDialog {
    pub(crate) fn from_request(req: &BakeRequest) -> Self {
        Self {
            scene: req.scene.clone(),
            res: if req.width == req.height {
                req.width.to_string()
            } else {
                format!("{}x{}", req.width, req.height)
            },
            cube: req.cube,
            tolerance: req.tolerance,
            method: req.method.clone(),
            shadows: req.shadows.clone(),
            glossy: req.glossy.clone(),
            bounces: req.bounces.clone(),
        }
    }

    /// The request the dialog describes, or why it is invalid.
    pub(crate) fn request(&self) -> anyhow::Result<BakeRequest> {
        let (width, height) = crate::cli::parse_res(&self.res)?;
        anyhow::ensure!(
            self.cube > 0,
            "the cubemap needs at least one texel per side"
        );
        anyhow::ensure!(
            self.tolerance > 0.0 && self.tolerance < 1.0,
            "the tolerance must be in (0, 1)"
        );
        let req = BakeRequest {
            scene: self.scene.clone(),
            width,
            height,
            cube: self.cube,
            tolerance: self.tolerance,
            method: self.method.clone(),
            shadows: self.shadows.clone(),
            glossy: self.glossy.clone(),
            bounces: self.bounces.clone(),
        };
        req.settings()?;
        let _: compress::Method = req.method.parse().map_err(anyhow::Error::msg)?;
        Ok(req)
    }
}

impl ViewerApp {
    /// The bake settings dialog, while one is open.
    pub(crate) fn bake_dialog_window(&mut self, ctx: &egui::Context) {
        let Some(dialog) = &mut self.bake_dialog else {
            return;
        };
        let mut open = true;
        let mut start = None;
        egui::Window::new("Bake settings")
            .open(&mut open)
            .collapsible(false)
            .show(ctx, |ui| {
                ui.label(format!("Scene: {}", dialog.scene.name()));
                egui::Grid::new("bake-grid").num_columns(2).show(ui, |ui| {
                    ui.label("Resolution");
                    ui.add(egui::TextEdit::singleline(&mut dialog.res).desired_width(80.0));
                    ui.end_row();
                    ui.label("Cubemap R");
                    ui.add(egui::DragValue::new(&mut dialog.cube).range(1..=128));
                    ui.end_row();
                    ui.label("Tolerance ε");
                    ui.add(
                        egui::DragValue::new(&mut dialog.tolerance)
                            .range(0.001..=0.5)
                            .speed(0.001),
                    );
                    ui.end_row();
                    ui.label("Method");
                    ui.horizontal(|ui| {
                        combo(ui, "", &mut dialog.method, &METHODS);
                        ui.add(egui::TextEdit::singleline(&mut dialog.method).desired_width(90.0));
                    });
                    ui.end_row();
                });
                ui.label("Effects");
                combo(ui, "shadows", &mut dialog.shadows, &TOGGLES);
                combo(ui, "glossy", &mut dialog.glossy, &TOGGLES);
                combo(ui, "bounces", &mut dialog.bounces, &BOUNCES);
                let l = 6 * dialog.cube * dialog.cube;
                ui.weak(format!("{l} lights; the bake traces every pixel × light."));
                match dialog.request() {
                    Ok(req) => {
                        if ui.button("Bake").clicked() {
                            start = Some(req);
                        }
                    }
                    Err(e) => {
                        ui.colored_label(egui::Color32::from_rgb(255, 110, 100), format!("{e:#}"));
                    }
                }
            });
        if let Some(req) = start {
            self.bake_dialog = None;
            self.start_bake(ctx, req, true);
        } else if !open {
            self.bake_dialog = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bake_dialog_checks_its_fields() {
        let req = BakeRequest {
            scene: SceneRef::Default,
            width: 64,
            height: 32,
            cube: 8,
            tolerance: 0.05,
            method: "adaptive".into(),
            shadows: "auto".into(),
            glossy: "on".into(),
            bounces: "1".into(),
        };
        let mut d = BakeDialog::from_request(&req);
        assert_eq!(d.res, "64x32");
        assert_eq!(d.request().expect("valid"), req);
        d.method = "nonsense".into();
        assert!(d.request().is_err());
        d.method = "adaptive".into();
        d.tolerance = 0.0;
        assert!(d.request().is_err());
        d.tolerance = 0.05;
        d.res = "0".into();
        assert!(d.request().is_err());
    }
}
