//! What a bake is asked to do: image and cube size, sample counts, forced effects, camera
//! overrides.

use std::str::FromStr;

use crate::error::BakeError;

/// An effect switch: decided by the effect plan (`Auto`) or forced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Toggle {
    /// Let the effect plan decide from the scene.
    #[default]
    Auto,
    /// Always simulate the effect.
    On,
    /// Never simulate the effect.
    Off,
}

impl FromStr for Toggle {
    type Err = BakeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "on" => Ok(Self::On),
            "off" => Ok(Self::Off),
            _ => Err(BakeError::Parse {
                what: "toggle",
                value: s.to_string(),
                expected: "auto|on|off",
            }),
        }
    }
}

impl std::fmt::Display for Toggle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::On => "on",
            Self::Off => "off",
        })
    }
}

/// Number of interreflection bounces: decided by the effect plan or fixed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Bounces {
    /// Let the effect plan decide (0 or 1), baking interreflection above
    /// [`crate::plan::INTERREFLECTION_THRESHOLD`] of the direct light.
    #[default]
    Auto,
    /// Let the effect plan decide, baking interreflection when its estimated share of the
    /// direct light exceeds this many per mille (a third of an image tolerance).
    AutoAbove(u32),
    /// Exactly this many bounces (0 = direct light only).
    Fixed(u32),
}

/// Most bounces accepted from text; each bounce multiplies the cost of a row.
pub const MAX_BOUNCES: u32 = 2;

impl Bounces {
    /// Whether the effect plan decides.
    pub fn is_auto(self) -> bool {
        matches!(self, Self::Auto | Self::AutoAbove(_))
    }
}

impl FromStr for Bounces {
    type Err = BakeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        if t == "auto" {
            return Ok(Self::Auto);
        }
        match t.parse::<u32>() {
            Ok(n) if n <= MAX_BOUNCES => Ok(Self::Fixed(n)),
            _ => Err(BakeError::Parse {
                what: "bounces",
                value: s.to_string(),
                expected: "auto|0|1|2",
            }),
        }
    }
}

impl std::fmt::Display for Bounces {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Auto | Self::AutoAbove(_) => f.write_str("auto"),
            Self::Fixed(n) => write!(f, "{n}"),
        }
    }
}

/// Command-line overrides of the scene's camera (docs/design.md §3): each given field replaces the
/// scene camera's (or the automatic framing's) value.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CameraOverride {
    /// Eye position in world space.
    pub eye: Option<glam::Vec3>,
    /// Point looked at.
    pub target: Option<glam::Vec3>,
    /// Up direction (need not be orthogonal to the view direction).
    pub up: Option<glam::Vec3>,
    /// Vertical field of view in degrees.
    pub fov_deg: Option<f32>,
}

/// Everything a bake needs besides the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct BakeSettings {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Cubemap resolution R (l = 6 R² lights).
    pub cube: usize,
    /// Stratified sub-texel samples per cubemap texel (1 = texel centres).
    pub texel_samples: u32,
    /// Stratified camera samples per pixel.
    pub camera_samples: u32,
    /// Cast shadows (visibility rays).
    pub shadows: Toggle,
    /// Evaluate the Phong lobe.
    pub glossy: Toggle,
    /// Interreflection bounces.
    pub bounces: Bounces,
    /// Camera overrides.
    pub camera: CameraOverride,
}

impl Default for BakeSettings {
    fn default() -> Self {
        Self {
            width: 256,
            height: 256,
            cube: 32,
            texel_samples: 1,
            camera_samples: 1,
            shadows: Toggle::Auto,
            glossy: Toggle::Auto,
            bounces: Bounces::Auto,
            camera: CameraOverride::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_toggles_and_bounces() {
        assert_eq!("ON".parse::<Toggle>().ok(), Some(Toggle::On));
        assert_eq!("off".parse::<Toggle>().ok(), Some(Toggle::Off));
        assert_eq!("auto".parse::<Toggle>().ok(), Some(Toggle::Auto));
        assert!("yes".parse::<Toggle>().is_err());
        assert_eq!("2".parse::<Bounces>().ok(), Some(Bounces::Fixed(2)));
        assert_eq!("auto".parse::<Bounces>().ok(), Some(Bounces::Auto));
        assert!("3".parse::<Bounces>().is_err());
        assert!("-1".parse::<Bounces>().is_err());
    }
}
