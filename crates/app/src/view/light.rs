//! The light the user steers: environment rotation, exposure, tone map, run-time accuracy, and
//! which environment is loaded.

use std::path::PathBuf;

/// Degrees of yaw (and pitch) per point dragged across the image.
pub(crate) const DRAG_DEG_PER_POINT: f32 = 0.4;

/// Where the environment comes from.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum EnvChoice {
    /// The built-in procedural sky with a sun.
    Sky {
        /// Sun elevation above the horizon, degrees.
        elevation_deg: f32,
        /// Sun azimuth, degrees (0 = towards −Z, 90 = towards +X).
        azimuth_deg: f32,
    },
    /// An .exr / .hdr map on disk.
    File(PathBuf),
}

impl EnvChoice {
    /// Parses the `--env` flag: `sky` or a path.
    pub(crate) fn from_flag(env: &str, elevation_deg: f32, azimuth_deg: f32) -> Self {
        if env == "sky" {
            Self::Sky {
                elevation_deg,
                azimuth_deg,
            }
        } else {
            Self::File(PathBuf::from(env))
        }
    }

    /// Short name for the picker.
    pub(crate) fn label(&self) -> String {
        match self {
            Self::Sky { .. } => "built-in sky".to_string(),
            Self::File(p) => p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| p.display().to_string()),
        }
    }

    /// Builds (or loads) the environment. Files can take a while: call off the UI thread.
    pub(crate) fn load(&self) -> anyhow::Result<render::Environment> {
        use anyhow::Context;
        match self {
            Self::Sky {
                elevation_deg,
                azimuth_deg,
            } => Ok(render::sky_environment(&render::SkyParams {
                sun_elevation_deg: *elevation_deg,
                sun_azimuth_deg: *azimuth_deg,
                ..Default::default()
            })),
            Self::File(path) => render::load_environment(path)
                .with_context(|| format!("loading environment {}", path.display())),
        }
    }
}

/// Environment maps offered in the picker (see [`crate::envmaps`]); none means the picker
/// offers the built-in sky alone.
pub(crate) fn known_envmaps() -> Vec<PathBuf> {
    crate::envmaps::or_sky()
}

/// The light as the user has set it; [`Self::frame_params`] is what the relighter sees.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct LightState {
    /// Environment turn about +Y, degrees, kept in (−180, 180].
    pub(crate) yaw_deg: f32,
    /// Environment tilt about +X, degrees, in [−90, 90].
    pub(crate) pitch_deg: f32,
    /// Environment roll about +Z, degrees.
    pub(crate) roll_deg: f32,
    /// Exposure in stops.
    pub(crate) exposure_ev: f32,
    /// Tone map.
    pub(crate) tonemap: render::Tonemap,
    /// Whether run-time truncation is on.
    pub(crate) truncate: bool,
    /// When `truncate` is on, the fraction of each block's squared singular values that may be
    /// discarded ([`render::FrameParams::accuracy`]).
    pub(crate) discard: f32,
    /// Whether the light turns by itself.
    pub(crate) auto_rotate: bool,
    /// Auto-rotate speed, degrees of yaw per second.
    pub(crate) speed_deg_s: f32,
}

impl LightState {
    /// The parameters of the next relight pass.
    pub(crate) fn frame_params(&self) -> render::FrameParams {
        render::FrameParams {
            yaw_deg: self.yaw_deg,
            pitch_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
            exposure_ev: self.exposure_ev,
            tonemap: self.tonemap,
            accuracy: self.truncate.then_some(self.discard),
        }
    }

    /// Turns the environment as a drag of `(dx, dy)` points across the image does: right turns
    /// the light to the right (yaw), down tilts it (pitch).
    pub(crate) fn drag(&mut self, dx: f32, dy: f32) {
        self.yaw_deg = wrap_degrees(self.yaw_deg + dx * DRAG_DEG_PER_POINT);
        self.pitch_deg = (self.pitch_deg + dy * DRAG_DEG_PER_POINT).clamp(-90.0, 90.0);
    }

    /// Advances auto-rotation by `dt` seconds.
    pub(crate) fn tick(&mut self, dt: f32) {
        if self.auto_rotate {
            self.yaw_deg = wrap_degrees(self.yaw_deg + self.speed_deg_s * dt);
        }
    }
}

/// Unit direction towards the built-in sky's sun, before the environment rotation.
pub(crate) fn sun_direction_unrotated(elevation_deg: f32, azimuth_deg: f32) -> glam::Vec3 {
    let (e, a) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    glam::Vec3::new(e.cos() * a.sin(), e.sin(), -e.cos() * a.cos())
}

/// Where the sun is once the environment is turned by `light` (what the image shows).
pub(crate) fn sun_direction(elevation_deg: f32, azimuth_deg: f32, light: &LightState) -> [f32; 3] {
    let d = sun_direction_unrotated(elevation_deg, azimuth_deg).as_dvec3();
    let r = render::rotation(
        light.yaw_deg as f64,
        light.pitch_deg as f64,
        light.roll_deg as f64,
    );
    (r * d).as_vec3().to_array()
}

/// Maps an angle into (−180, 180].
pub(crate) fn wrap_degrees(a: f32) -> f32 {
    let r = (a + 180.0).rem_euclid(360.0) - 180.0;
    if r == -180.0 { 180.0 } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> LightState {
        LightState {
            yaw_deg: 170.0,
            pitch_deg: 80.0,
            roll_deg: 0.0,
            exposure_ev: 0.0,
            tonemap: render::Tonemap::default(),
            truncate: false,
            discard: 0.01,
            auto_rotate: false,
            speed_deg_s: 30.0,
        }
    }

    #[test]
    fn angles_wrap_into_half_open_range() {
        assert_eq!(wrap_degrees(190.0), -170.0);
        assert_eq!(wrap_degrees(-180.0), 180.0);
        assert_eq!(wrap_degrees(540.0), 180.0);
        assert_eq!(wrap_degrees(-30.0), -30.0);
    }

    #[test]
    fn drag_turns_yaw_and_clamps_pitch() {
        let mut s = state();
        s.drag(50.0, 50.0);
        assert!((s.yaw_deg - wrap_degrees(170.0 + 50.0 * DRAG_DEG_PER_POINT)).abs() < 1e-4);
        assert_eq!(s.pitch_deg, 90.0);
        assert_eq!(s.frame_params().accuracy, None);
        s.truncate = true;
        assert_eq!(s.frame_params().accuracy, Some(0.01));
    }

    #[test]
    fn auto_rotate_only_when_on() {
        let mut s = state();
        s.tick(1.0);
        assert_eq!(s.yaw_deg, 170.0);
        s.auto_rotate = true;
        s.tick(0.5);
        assert!((s.yaw_deg - (-175.0)).abs() < 1e-4);
    }

    #[test]
    fn sun_turns_with_yaw_about_y() {
        let mut s = state();
        (s.yaw_deg, s.pitch_deg) = (90.0, 0.0);
        // Azimuth 0 is towards −Z; a quarter turn about +Y takes −Z to −X.
        let d = sun_direction(0.0, 0.0, &s);
        assert!(
            (d[0] + 1.0).abs() < 1e-5 && d[1].abs() < 1e-5 && d[2].abs() < 1e-5,
            "{d:?}"
        );
        let up = sun_direction_unrotated(90.0, 0.0);
        assert!((up.y - 1.0).abs() < 1e-6);
    }

    #[test]
    fn env_flag_parses() {
        assert!(matches!(
            EnvChoice::from_flag("sky", 10.0, 20.0),
            EnvChoice::Sky { .. }
        ));
        assert_eq!(
            EnvChoice::from_flag("a/b.exr", 0.0, 0.0),
            EnvChoice::File(PathBuf::from("a/b.exr"))
        );
        assert_eq!(EnvChoice::from_flag("a/b.exr", 0.0, 0.0).label(), "b.exr");
    }
}
