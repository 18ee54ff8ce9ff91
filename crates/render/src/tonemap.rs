//! Exposure, tone maps and sRGB encoding: the CPU twin of `shaders/tonemap.wgsl` (same
//! formulas, same order of operations, in f32).

use std::str::FromStr;

use crate::error::RenderError;

/// Tone-mapping operator applied after exposure, per channel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Tonemap {
    /// Narkowicz's fit of the ACES filmic curve, `x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)`.
    #[default]
    Aces,
    /// Reinhard, `x / (1 + x)`.
    Reinhard,
    /// None: clamp to `[0, 1]`.
    None,
}

impl Tonemap {
    /// The code the shader switches on (`Frame::tonemap`).
    pub fn code(self) -> u32 {
        match self {
            Tonemap::Aces => 0,
            Tonemap::Reinhard => 1,
            Tonemap::None => 2,
        }
    }
}

impl FromStr for Tonemap {
    type Err = RenderError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "aces" => Ok(Tonemap::Aces),
            "reinhard" => Ok(Tonemap::Reinhard),
            "none" => Ok(Tonemap::None),
            other => Err(RenderError::BadParameter(format!(
                "unknown tone map '{other}' (expected aces, reinhard or none)"
            ))),
        }
    }
}

/// Exposures beyond ±this many stops act as this many: `2^±126` is the widest power of two
/// f32 holds as a normal number, so the factor stays finite and non-zero.
pub const MAX_EXPOSURE_EV: f32 = 126.0;

/// Exposed values are clamped to this before the tone map: the tone maps are saturated there
/// (ACES above 1, Reinhard 1 in f32), and `x²` stays finite, so an extreme exposure gives
/// white, never the NaN of `∞/∞` (black).
pub const MAX_EXPOSED: f32 = 1e18;

/// Linear exposure factor `2^ev`, with `ev` clamped to ±[`MAX_EXPOSURE_EV`].
pub fn exposure_scale(exposure_ev: f32) -> f32 {
    exposure_ev.clamp(-MAX_EXPOSURE_EV, MAX_EXPOSURE_EV).exp2()
}

/// Tone-maps one exposed, linear channel value into `[0, 1]` (clamped to [`MAX_EXPOSED`]
/// first).
pub fn tonemap_channel(x: f32, tm: Tonemap) -> f32 {
    let x = x.clamp(0.0, MAX_EXPOSED);
    let y = match tm {
        Tonemap::Aces => (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14),
        Tonemap::Reinhard => x / (1.0 + x),
        Tonemap::None => x,
    };
    y.clamp(0.0, 1.0)
}

/// The sRGB transfer function (IEC 61966-2-1) of a value in `[0, 1]`.
pub fn srgb_encode(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Exposure, tone map and sRGB encoding of linear RGB pixels into RGBA8 (alpha 255).
pub fn tonemap_to_srgb8(linear: &[[f32; 3]], exposure_ev: f32, tm: Tonemap) -> Vec<u8> {
    let k = exposure_scale(exposure_ev);
    let mut out = Vec::with_capacity(linear.len() * 4);
    for px in linear {
        for &v in px {
            let e = srgb_encode(tonemap_channel(v * k, tm));
            out.push((e * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8);
        }
        out.push(255);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!("aces".parse::<Tonemap>().unwrap(), Tonemap::Aces);
        assert_eq!("Reinhard".parse::<Tonemap>().unwrap(), Tonemap::Reinhard);
        assert_eq!("none".parse::<Tonemap>().unwrap(), Tonemap::None);
        assert!("filmic".parse::<Tonemap>().is_err());
    }

    #[test]
    fn known_values() {
        // sRGB of 0.5 is 0.7354; 0.18 grey is 0.4614.
        assert!((srgb_encode(0.5) - 0.735_357).abs() < 1e-5);
        assert!((srgb_encode(0.18) - 0.461_356).abs() < 1e-5);
        assert!((tonemap_channel(1.0, Tonemap::Reinhard) - 0.5).abs() < 1e-7);
        // ACES fit at 1.0: 2.54 / 3.16.
        assert!((tonemap_channel(1.0, Tonemap::Aces) - 2.54 / 3.16).abs() < 1e-6);
        assert_eq!(tonemap_channel(7.0, Tonemap::None), 1.0);
        assert_eq!(tonemap_channel(-1.0, Tonemap::Aces), 0.0);
        let px = tonemap_to_srgb8(&[[0.5, 0.25, 0.0]], 1.0, Tonemap::None);
        assert_eq!(px, vec![255, 188, 0, 255]);
    }

    /// Extreme exposures saturate: white for any lit value, black for none, with every tone
    /// map (an overflow to `∞/∞` once gave black for ACES at +200 and Reinhard at +1000).
    #[test]
    fn extreme_exposures_saturate() {
        for tm in [Tonemap::Aces, Tonemap::Reinhard, Tonemap::None] {
            for ev in [127.0, 200.0, 1000.0, f32::MAX] {
                let px = tonemap_to_srgb8(&[[1e-3, 1.0, 3e38]], ev, tm);
                assert_eq!(px, vec![255, 255, 255, 255], "{tm:?} at {ev}");
                assert_eq!(tonemap_to_srgb8(&[[0.0; 3]], ev, tm), vec![0, 0, 0, 255]);
            }
            for ev in [-200.0, -1000.0, f32::MIN] {
                let px = tonemap_to_srgb8(&[[1.0, 1e3, 3e38]], ev, tm);
                assert!(px[..2] == [0, 0], "{tm:?} at {ev}: {px:?}");
            }
            assert_eq!(tonemap_channel(f32::INFINITY, tm), 1.0);
        }
        assert!(exposure_scale(1000.0).is_finite() && exposure_scale(-1000.0) > 0.0);
    }
}
