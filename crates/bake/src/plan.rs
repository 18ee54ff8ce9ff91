//! The effect plan: which effects this scene and view call for, decided before any
//! transport ray is traced, each with the reason, and honouring forced settings.
//!
//! - **Shadows** are traced unless no geometry can occlude a visible point. The proof used is
//!   convexity from the view: for every triangle a camera ray hit, with its plane oriented
//!   towards the eye, every vertex of the scene lies on or behind that plane. Then the open
//!   half-space above any visible point is empty, so every visibility ray would miss (a lone
//!   convex object, an open plane). The test stops with "shadows on" at the first vertex in
//!   front, or when its work budget runs out.
//! - The **glossy** lobe is evaluated only for visible points whose lobe matters
//!   ([`crate::material::Shading::lobe_matters`]); other lobes are folded into the Lambert term.
//! - **Interreflection** (one bounce) is baked when a pilot estimate of the indirect light
//!   relative to the direct light at visible points exceeds [`INTERREFLECTION_THRESHOLD`]; a
//!   scene that is convex from the view has none.

use std::fmt;

use glam::Vec3;

use crate::scene::Scene;
use crate::settings::{Bounces, Toggle};

/// Pilot ratio of indirect to direct light above which interreflection is baked automatically.
pub const INTERREFLECTION_THRESHOLD: f64 = 0.2;

/// Point-plane tests the convexity proof may spend before it gives up (and shadows stay on).
pub const CONVEXITY_BUDGET: u64 = 200_000_000;

/// One effect's decision.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EffectChoice {
    /// Whether the effect is simulated.
    pub on: bool,
    /// Whether the setting forced the decision (otherwise the plan decided).
    pub forced: bool,
    /// Why, in words.
    pub reason: String,
}

/// The plan for one bake.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EffectPlan {
    /// Visibility rays towards every light texel.
    pub shadows: EffectChoice,
    /// The normalised Phong lobe.
    pub glossy: EffectChoice,
    /// Indirect light (see `bounces`).
    pub interreflection: EffectChoice,
    /// Number of bounces baked (0 when interreflection is off).
    pub bounces: u32,
    /// Monte Carlo gather paths per pixel for interreflection.
    pub indirect_paths: u32,
}

impl fmt::Display for EffectPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let line = |f: &mut fmt::Formatter<'_>, name: &str, c: &EffectChoice| {
            writeln!(
                f,
                "  {name:<16} {:<3} ({}) {}",
                if c.on { "on" } else { "off" },
                if c.forced { "forced" } else { "auto" },
                c.reason
            )
        };
        writeln!(f, "effect plan:")?;
        line(f, "shadows", &self.shadows)?;
        line(f, "glossy", &self.glossy)?;
        line(f, "interreflection", &self.interreflection)?;
        if self.bounces > 0 {
            writeln!(
                f,
                "  {:<16} {} bounce(s), {} paths per pixel",
                "", self.bounces, self.indirect_paths
            )?;
        }
        Ok(())
    }
}

/// Outcome of the convexity-from-the-view test.
#[derive(Clone, Debug, PartialEq)]
pub enum Convexity {
    /// Every scene vertex is on or behind every visible triangle's plane.
    Convex {
        /// Visible triangles tested.
        visible: usize,
    },
    /// A vertex lies in front of a visible triangle.
    Occluder {
        /// The visible triangle.
        tri: usize,
        /// Distance of the vertex in front of its plane.
        distance: f32,
    },
    /// The budget ran out before a proof.
    Undecided {
        /// Tests done.
        tests: u64,
    },
    /// No pixel sees the scene.
    NothingVisible,
}

/// Tests whether the scene is convex as seen from `eye` (module docs). `visible` lists the
/// triangles that camera rays hit.
pub fn convexity(scene: &Scene, visible: &[u32], eye: Vec3, budget: u64) -> Convexity {
    if visible.is_empty() {
        return Convexity::NothingVisible;
    }
    let extent = scene
        .bounds()
        .map(|(lo, hi)| (hi - lo).max_element())
        .unwrap_or(1.0);
    let tol = 1e-5 * extent;
    let verts: Vec<Vec3> = scene.positions.iter().flatten().copied().collect();
    let mut tests = 0u64;
    for &t in visible {
        let p = scene.positions[t as usize];
        let mut n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
        if n.dot(eye - p[0]) < 0.0 {
            n = -n;
        }
        let d0 = n.dot(p[0]);
        if let Some(q) = verts.iter().find(|q| n.dot(**q) - d0 > tol) {
            return Convexity::Occluder {
                tri: t as usize,
                distance: n.dot(*q) - d0,
            };
        }
        tests += verts.len() as u64;
        if tests > budget {
            return Convexity::Undecided { tests };
        }
    }
    Convexity::Convex {
        visible: visible.len(),
    }
}

/// What the bake found out about the scene before planning.
#[derive(Clone, Debug)]
pub struct Evidence {
    /// The convexity test (only run when shadows or interreflection are automatic).
    pub convexity: Option<Convexity>,
    /// Visible camera samples.
    pub visible_samples: usize,
    /// Visible samples whose lobe matters.
    pub glossy_samples: usize,
    /// Visible samples with any specular weight.
    pub specular_samples: usize,
    /// The largest Phong exponent among the glossy samples.
    pub max_exponent: f32,
    /// Pilot ratio of indirect to direct light, if measured.
    pub indirect_ratio: Option<f64>,
    /// The exponent limit of the cube resolution ([`crate::material::max_exponent`]).
    pub exponent_limit: f32,
}

/// Default Monte Carlo paths per pixel for interreflection.
pub const INDIRECT_PATHS: u32 = 16;

/// Builds the plan from the settings and the evidence.
pub fn decide(shadows: Toggle, glossy: Toggle, bounces: Bounces, ev: &Evidence) -> EffectPlan {
    let convex_reason = |c: &Option<Convexity>| match c {
        Some(Convexity::Convex { visible }) => Some(format!(
            "convex from the view: all vertices lie behind the planes of the {visible} visible \
             triangles"
        )),
        Some(Convexity::NothingVisible) => Some("no pixel sees the scene".to_string()),
        _ => None,
    };
    let shadows = match shadows {
        Toggle::On => forced(true, "--shadows on"),
        Toggle::Off => forced(false, "--shadows off"),
        Toggle::Auto => match (&ev.convexity, convex_reason(&ev.convexity)) {
            (_, Some(r)) => auto(
                false,
                format!("{r}, so nothing can occlude a visible point"),
            ),
            (Some(Convexity::Occluder { tri, distance }), _) => auto(
                true,
                format!(
                    "geometry can occlude visible points (a vertex lies {distance:.3e} in front \
                     of visible triangle {tri})"
                ),
            ),
            (Some(Convexity::Undecided { tests }), _) => auto(
                true,
                format!("could not prove the scene convex within {tests} tests; tracing shadows"),
            ),
            _ => auto(true, "occlusion not analysed"),
        },
    };
    let glossy = match glossy {
        Toggle::On => forced(
            true,
            format!(
                "--glossy on ({} of {} visible samples have a specular lobe)",
                ev.specular_samples, ev.visible_samples
            ),
        ),
        Toggle::Off => forced(false, "--glossy off (lobes folded into Lambert)"),
        Toggle::Auto if ev.glossy_samples > 0 => auto(
            true,
            format!(
                "{} of {} visible samples have a lobe that matters (s ≥ {}, peak ≥ {}·k_d/π); \
                 sharpest s = {:.0}",
                ev.glossy_samples,
                ev.visible_samples,
                crate::material::GLOSSY_MIN_EXPONENT,
                crate::material::GLOSSY_MIN_PEAK_RATIO,
                ev.max_exponent
            ),
        ),
        Toggle::Auto => auto(
            false,
            format!(
                "no visible material is glossy enough (lobes broader than s = {} or fainter \
                 than {}·k_d/π are folded into Lambert; this cube resolves s ≤ {:.1})",
                crate::material::GLOSSY_MIN_EXPONENT,
                crate::material::GLOSSY_MIN_PEAK_RATIO,
                ev.exponent_limit
            ),
        ),
    };
    let (interreflection, n) = match bounces {
        Bounces::Fixed(0) => (forced(false, "--bounces 0"), 0),
        Bounces::Fixed(n) => (forced(true, format!("--bounces {n}")), n),
        Bounces::Auto | Bounces::AutoAbove(_) => {
            let (threshold, why) = match bounces {
                Bounces::AutoAbove(m) => (m as f64 / 1000.0, ", a third of the image tolerance"),
                _ => (INTERREFLECTION_THRESHOLD, ""),
            };
            match (convex_reason(&ev.convexity), ev.indirect_ratio) {
                (Some(r), _) => (
                    auto(
                        false,
                        format!("{r}, so no visible point sees other geometry"),
                    ),
                    0,
                ),
                (None, Some(q)) if q > threshold => (
                    auto(
                        true,
                        format!(
                            "pilot estimate: indirect ≈ {:.1}% of direct light at visible points \
                         (> {:.1}%{why})",
                            100.0 * q,
                            100.0 * threshold
                        ),
                    ),
                    1,
                ),
                (None, Some(q)) => (
                    auto(
                        false,
                        format!(
                            "pilot estimate: indirect ≈ {:.1}% of direct light at visible points \
                         (≤ {:.1}%{why})",
                            100.0 * q,
                            100.0 * threshold
                        ),
                    ),
                    0,
                ),
                (None, None) => (auto(false, "not measured"), 0),
            }
        }
    };
    EffectPlan {
        shadows,
        glossy,
        interreflection,
        bounces: n,
        indirect_paths: if n > 0 { INDIRECT_PATHS } else { 0 },
    }
}

fn forced(on: bool, reason: impl Into<String>) -> EffectChoice {
    EffectChoice {
        on,
        forced: true,
        reason: reason.into(),
    }
}

fn auto(on: bool, reason: impl Into<String>) -> EffectChoice {
    EffectChoice {
        on,
        forced: false,
        reason: reason.into(),
    }
}
