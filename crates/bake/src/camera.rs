//! The view: a pinhole camera from the scene, an automatic framing, or command-line
//! overrides (docs/design.md §3: +Y up, vertical field of view, row 0 at the top, pixel `(i, j)`
//! centred at `((j + ½)/W, (i + ½)/H)`).

use glam::Vec3;

use crate::error::BakeError;
use crate::settings::CameraOverride;

/// A look-at camera: eye, target, up and vertical field of view in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraSpec {
    /// Eye position.
    pub eye: Vec3,
    /// Point looked at.
    pub target: Vec3,
    /// Up direction (not necessarily orthogonal to the view).
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov_deg: f32,
}

/// Field of view of the automatic framing, in degrees.
pub const AUTO_FOV_DEG: f32 = 40.0;

impl CameraSpec {
    /// Frames the bounding box `(lo, hi)`: looks at its centre from the +Z side, 25° above
    /// the horizon, far enough that the bounding sphere fits the vertical field of view.
    pub fn frame(lo: Vec3, hi: Vec3, fov_deg: f32) -> Self {
        let centre = 0.5 * (lo + hi);
        let radius = (0.5 * (hi - lo).length()).max(1e-6);
        let half = (0.5 * fov_deg.to_radians()).clamp(0.05, 1.5);
        let dist = radius / half.sin() * 1.05;
        let elevation = 25f32.to_radians();
        let dir = Vec3::new(0.0, elevation.sin(), elevation.cos());
        Self {
            eye: centre + dir * dist,
            target: centre,
            up: Vec3::Y,
            fov_deg,
        }
    }

    /// Replaces the fields given in `o`.
    pub fn with_override(&self, o: &CameraOverride) -> Self {
        Self {
            eye: o.eye.unwrap_or(self.eye),
            target: o.target.unwrap_or(self.target),
            up: o.up.unwrap_or(self.up),
            fov_deg: o.fov_deg.unwrap_or(self.fov_deg),
        }
    }
}

/// A pinhole camera ready to generate rays for a `width × height` image.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    spec: CameraSpec,
    eye: Vec3,
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    width: u32,
    height: u32,
}

impl Camera {
    /// Checks the spec (finite, eye ≠ target, fov in (0°, 180°)) and builds the basis. An up
    /// vector parallel to the view direction is replaced by the nearest world axis that is not.
    pub fn new(spec: CameraSpec, width: u32, height: u32) -> Result<Self, BakeError> {
        let finite = spec.eye.is_finite() && spec.target.is_finite() && spec.up.is_finite();
        if !finite {
            return Err(BakeError::InvalidSetting(format!(
                "camera has non-finite values: {spec:?}"
            )));
        }
        if !(spec.fov_deg > 0.0 && spec.fov_deg < 179.0) {
            return Err(BakeError::InvalidSetting(format!(
                "field of view {}° is outside (0°, 179°)",
                spec.fov_deg
            )));
        }
        let forward = (spec.target - spec.eye).normalize_or_zero();
        if forward == Vec3::ZERO {
            return Err(BakeError::InvalidSetting(
                "camera eye and target coincide".into(),
            ));
        }
        let mut up_hint = spec.up.normalize_or_zero();
        if up_hint.cross(forward).length() < 1e-4 {
            up_hint = [Vec3::Y, Vec3::Z, Vec3::X]
                .into_iter()
                .find(|a| a.cross(forward).length() > 0.1)
                .unwrap_or(Vec3::Y);
        }
        let right = forward.cross(up_hint).normalize();
        let up = right.cross(forward);
        Ok(Self {
            spec,
            eye: spec.eye,
            forward,
            right,
            up,
            width,
            height,
        })
    }

    /// The spec the camera was built from.
    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Eye position.
    pub fn eye(&self) -> Vec3 {
        self.eye
    }

    /// Unit direction through the point `(row + dy, col + dx)` of the image, with
    /// `(dx, dy) = (½, ½)` the pixel centre.
    pub fn direction(&self, row: u32, col: u32, dx: f32, dy: f32) -> Vec3 {
        let tan = (0.5 * self.spec.fov_deg.to_radians()).tan();
        let aspect = self.width as f32 / self.height as f32;
        let x = (2.0 * (col as f32 + dx) / self.width as f32 - 1.0) * tan * aspect;
        let y = (1.0 - 2.0 * (row as f32 + dy) / self.height as f32) * tan;
        (self.forward + x * self.right + y * self.up).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_pixel_looks_at_target_and_row_zero_is_up() {
        let spec = CameraSpec {
            eye: Vec3::new(0.0, 0.0, 5.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            fov_deg: 60.0,
        };
        let cam = Camera::new(spec, 3, 3).unwrap();
        assert!(cam.direction(1, 1, 0.5, 0.5).dot(-Vec3::Z) > 0.999_999);
        assert!(cam.direction(0, 1, 0.5, 0.5).y > 0.0);
        assert!(cam.direction(1, 2, 0.5, 0.5).x > 0.0);
        // The top edge of the image is at half the vertical field of view.
        let top = cam.direction(0, 1, 0.5, 0.0);
        assert!((top.y.atan2(-top.z).to_degrees() - 30.0).abs() < 1e-3);
        assert!(
            Camera::new(
                CameraSpec {
                    target: spec.eye,
                    ..spec
                },
                3,
                3
            )
            .is_err()
        );
        assert!(
            Camera::new(
                CameraSpec {
                    fov_deg: f32::NAN,
                    ..spec
                },
                3,
                3
            )
            .is_err()
        );
    }
}
