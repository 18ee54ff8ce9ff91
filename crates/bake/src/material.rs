//! Materials: glTF metallic-roughness mapped onto Lambert + normalised Phong.
//!
//! # The mapping
//!
//! A glTF material gives a base colour `b` (factor × texture, linear RGB), a metallic value `m`
//! and a perceptual roughness `r` (factor × texture); relight adds a dielectric specular scale
//! `c` ([`Material::specular`], 1 for glTF, 0 for a pure Lambertian surface). It shades with
//!
//! ```text
//! f_r(x, v, ω) = b · t(x, v, ω),
//! t(x, v, ω)   = k_d / π  +  k_s · (s + 2) / (2π) · max(0, ω·ρ)^s ,
//! ```
//!
//! where `ρ` is the mirror direction of `v` about the shading normal and
//!
//! - `α = r²` (the usual remapping of perceptual roughness),
//! - `s = 2/α² − 2` (the Phong exponent whose lobe matches a Beckmann/GGX lobe of width `α`),
//!   clamped above by [`max_exponent`] so the lobe is never narrower than a cubemap texel,
//! - `k_d = (1 − m)(1 − 0.04 c)` (metals have no diffuse term; a dielectric's diffuse part
//!   keeps what its specular reflection leaves),
//! - `F0 = mix(0.04 c, b, m)` per channel, and `k_s = lum(F0) / max(lum(b), 0.02)` (Rec. 709
//!   luminance).
//!
//! T rows are monochrome and the renderer multiplies by the pixel's albedo `a_x = b`, so the
//! factorisation `f_r = a_x · t` is exact for metals (`F0 = b`) and for the diffuse term. A
//! dielectric's specular is white (`F0 = 0.04`); it is approximated by a specular of the base
//! colour's hue with the same luminance, `b · 0.04 / lum(b)`. (A black dielectric therefore
//! loses its highlight.) The normalised lobe integrates to one against the cosine when
//! `ρ = n` (normal incidence), so `k_s` is the lobe's albedo there.
//!
//! Broad lobes (`s <` [`GLOSSY_MIN_EXPONENT`]) and lobes too faint to matter are folded into the
//! Lambert term, `k_d ← k_d + k_s` (exact for `s = 0`, where the lobe is `1/π`), unless the glossy
//! effect is forced on: see the effect plan.

/// Rec. 709 luminance of a linear RGB colour.
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Lobes broader than this exponent are treated as Lambertian by the automatic plan.
pub const GLOSSY_MIN_EXPONENT: f32 = 8.0;

/// The automatic plan keeps a lobe whose peak is at least this fraction of the diffuse level
/// `k_d / π` (or any lobe when `k_d = 0`).
pub const GLOSSY_MIN_PEAK_RATIO: f32 = 0.1;

/// Largest Phong exponent used with a cubemap of resolution `r`: a lobe `cos^s` has angular
/// standard deviation ≈ `1/√s`, and a texel spans ≈ `π/(2R)`, so `s ≤ (2R/π)²` keeps the lobe at
/// least one texel wide (sharper lobes would alias between texel centres).
pub fn max_exponent(r: usize) -> f32 {
    let w = 2.0 * r as f32 / std::f32::consts::PI;
    (w * w).max(1.0)
}

/// UV transform of `KHR_texture_transform`: `uv' = T · R · S · uv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvTransform {
    /// Translation.
    pub offset: [f32; 2],
    /// Rotation in radians (counter-clockwise in UV space).
    pub rotation: f32,
    /// Scale.
    pub scale: [f32; 2],
}

impl Default for UvTransform {
    fn default() -> Self {
        Self {
            offset: [0.0, 0.0],
            rotation: 0.0,
            scale: [1.0, 1.0],
        }
    }
}

impl UvTransform {
    /// Applies the transform to a UV coordinate.
    pub fn apply(&self, uv: [f32; 2]) -> [f32; 2] {
        let (x, y) = (uv[0] * self.scale[0], uv[1] * self.scale[1]);
        let (s, c) = self.rotation.sin_cos();
        [
            c * x + s * y + self.offset[0],
            -s * x + c * y + self.offset[1],
        ]
    }
}

/// A reference from a material to a texture of the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureRef {
    /// Index into the scene's textures.
    pub texture: usize,
    /// Texture-coordinate transform.
    pub transform: UvTransform,
}

/// An 8-bit RGBA texture, sampled bilinearly with wrap-around.
#[derive(Clone, Debug)]
pub struct Texture {
    width: u32,
    height: u32,
    rgba: Vec<[u8; 4]>,
    srgb: bool,
}

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

impl Texture {
    /// A texture from RGBA8 texels (row 0 at the top, as glTF images are stored). `srgb`
    /// marks colour data to be linearised when sampled. `None` if the sizes disagree.
    pub fn new(width: u32, height: u32, rgba: Vec<[u8; 4]>, srgb: bool) -> Option<Self> {
        (width > 0 && height > 0 && rgba.len() == width as usize * height as usize).then_some(
            Self {
                width,
                height,
                rgba,
                srgb,
            },
        )
    }

    fn texel(&self, x: i64, y: i64) -> [f32; 4] {
        let (w, h) = (self.width as i64, self.height as i64);
        let p = self.rgba[(y.rem_euclid(h) * w + x.rem_euclid(w)) as usize];
        let f = |c: u8| {
            let v = c as f32 / 255.0;
            if self.srgb { srgb_to_linear(v) } else { v }
        };
        [f(p[0]), f(p[1]), f(p[2]), p[3] as f32 / 255.0]
    }

    /// Bilinear sample at `uv` (repeat wrapping), linear values.
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 4] {
        let x = uv[0] * self.width as f32 - 0.5;
        let y = uv[1] * self.height as f32 - 0.5;
        if !(x.is_finite() && y.is_finite()) {
            return self.texel(0, 0);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let c = [
            self.texel(x0, y0),
            self.texel(x0 + 1, y0),
            self.texel(x0, y0 + 1),
            self.texel(x0 + 1, y0 + 1),
        ];
        let mut out = [0.0; 4];
        for k in 0..4 {
            out[k] = (c[0][k] * (1.0 - fx) + c[1][k] * fx) * (1.0 - fy)
                + (c[2][k] * (1.0 - fx) + c[3][k] * fx) * fy;
        }
        out
    }
}

/// A glTF metallic-roughness material (see the module docs for how it is shaded).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Name, for messages.
    pub name: String,
    /// Linear base colour factor.
    pub base_color: [f32; 3],
    /// Base colour texture (sRGB), multiplied by the factor.
    pub base_color_texture: Option<TextureRef>,
    /// Metallic factor in [0, 1].
    pub metallic: f32,
    /// Perceptual roughness factor in [0, 1].
    pub roughness: f32,
    /// Metallic (B) / roughness (G) texture, multiplied by the factors.
    pub metallic_roughness_texture: Option<TextureRef>,
    /// Scale `c` of the dielectric reflectance `F0 = 0.04 c` (1 for glTF materials; 0 makes
    /// a dielectric a pure Lambertian reflector of albedo `b`).
    pub specular: f32,
}

impl Default for Material {
    /// The glTF default material is fully metallic and rough; relight's default is a white
    /// rough dielectric (pure Lambert), which is what an untextured scene usually means.
    fn default() -> Self {
        Self::lambert([0.8, 0.8, 0.8])
    }
}

impl Material {
    /// A pure Lambertian material of albedo `base_color` (`f_r = b/π`: no specular).
    pub fn lambert(base_color: [f32; 3]) -> Self {
        Self {
            name: String::new(),
            base_color,
            base_color_texture: None,
            metallic: 0.0,
            roughness: 1.0,
            metallic_roughness_texture: None,
            specular: 0.0,
        }
    }

    /// A glTF metallic-roughness material without textures (dielectric `F0 = 0.04`).
    pub fn metal_rough(base_color: [f32; 3], metallic: f32, roughness: f32) -> Self {
        Self {
            metallic,
            roughness,
            specular: 1.0,
            ..Self::lambert(base_color)
        }
    }
}

/// Shading parameters of one surface point, in the monochrome factorisation `f_r = a_x · t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// The pixel albedo `a_x` (linear base colour).
    pub albedo: [f32; 3],
    /// Lambert weight `k_d` (the term is `k_d / π`).
    pub kd: f32,
    /// Phong weight `k_s` relative to the albedo.
    pub ks: f32,
    /// Phong exponent `s` (already clamped to the cube's resolution).
    pub s: f32,
}

impl Shading {
    /// Shading of base colour `b`, metallic `m`, roughness `r` and specular scale `c` (module
    /// docs), with the exponent clamped to `s_max`.
    pub fn from_metal_rough(b: [f32; 3], m: f32, r: f32, c: f32, s_max: f32) -> Self {
        let sanitize = |v: f32, lo: f32, hi: f32| if v.is_finite() { v.clamp(lo, hi) } else { lo };
        let b = b.map(|c| sanitize(c, 0.0, 1.0));
        let m = sanitize(m, 0.0, 1.0);
        let r = sanitize(r, 0.0, 1.0);
        let c = sanitize(c, 0.0, 25.0);
        let alpha = (r * r).max(1e-4);
        let s = (2.0 / (alpha * alpha) - 2.0).clamp(0.0, s_max);
        let f0 = b.map(|ch| 0.04 * c * (1.0 - m) + ch * m);
        Self {
            albedo: b,
            kd: (1.0 - m) * (1.0 - 0.04 * c).max(0.0),
            ks: luminance(f0) / luminance(b).max(0.02),
            s,
        }
    }

    /// Whether the automatic plan keeps this point's Phong lobe (module docs).
    pub fn lobe_matters(&self) -> bool {
        self.ks > 0.0
            && self.s >= GLOSSY_MIN_EXPONENT
            && (self.kd <= 0.0 || self.ks * (self.s + 2.0) * 0.5 >= GLOSSY_MIN_PEAK_RATIO * self.kd)
    }

    /// The same point with its lobe folded into the Lambert term.
    pub fn folded(&self) -> Self {
        Self {
            kd: self.kd + self.ks,
            ks: 0.0,
            s: 0.0,
            ..*self
        }
    }

    /// The cosine `c` below which the lobe `cos^s` is under 2⁻¹⁰⁰ of its peak: `2^(−100/s)`
    /// (0 for `s ≤ 0`). The direct pass reads the lobe as zero there: that skips the `powf`
    /// of every light outside the lobe (most of them for a sharp one), and keeps `cos^s`
    /// from underflowing to the subnormal values that slow f32 products down (a lobe of
    /// `s = 415` reaches 10⁻⁴⁵); what is dropped is below 10⁻³⁰ of the lobe's peak.
    #[inline]
    pub fn lobe_cutoff(s: f32) -> f32 {
        if s > 0.0 { (-100.0 / s).exp2() } else { 0.0 }
    }

    /// The normalised Phong lobe `(s + 2)/(2π) · max(0, cos)^s` for `cos = ω·ρ`.
    #[inline]
    pub fn phong(s: f32, cos: f32) -> f32 {
        if cos <= 0.0 {
            0.0
        } else {
            (s + 2.0) * (0.5 / std::f32::consts::PI) * cos.powf(s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_matches_the_documented_formulas() {
        // Metal: k_d = 0, k_s = 1 (F0 = b), α = 0.25 → s = 2/0.0625 − 2 = 30.
        let m = Shading::from_metal_rough([0.9, 0.6, 0.3], 1.0, 0.5, 1.0, 1e6);
        assert_eq!(m.kd, 0.0);
        assert!((m.ks - 1.0).abs() < 1e-6);
        assert!((m.s - 30.0).abs() < 1e-3);
        // White dielectric: k_s = 0.04.
        let d = Shading::from_metal_rough([1.0, 1.0, 1.0], 0.0, 1.0, 1.0, 1e6);
        assert!((d.ks - 0.04).abs() < 1e-6 && (d.kd - 0.96).abs() < 1e-6 && d.s == 0.0);
        // Folded, a white dielectric reflects exactly its albedo.
        assert!((d.folded().kd - 1.0).abs() < 1e-6);
        let l = Shading::from_metal_rough([0.5; 3], 0.0, 1.0, 0.0, 1e6);
        assert!(l.ks == 0.0 && l.kd == 1.0);
        assert!(!d.lobe_matters());
        assert!(m.lobe_matters());
        // Clamping by the cube resolution.
        let sharp = Shading::from_metal_rough([1.0; 3], 1.0, 0.0, 1.0, max_exponent(4));
        assert!((sharp.s - max_exponent(4)).abs() < 1e-6);
        // NaN inputs are sanitised.
        let n = Shading::from_metal_rough([f32::NAN; 3], f32::NAN, f32::NAN, f32::NAN, 100.0);
        assert!(n.kd.is_finite() && n.ks.is_finite() && n.s.is_finite());
    }

    #[test]
    fn texture_samples_bilinearly_with_wrap() {
        let t = Texture::new(2, 1, vec![[0, 0, 0, 255], [255, 255, 255, 255]], false).unwrap();
        // Texel centres.
        assert!((t.sample([0.25, 0.5])[0] - 0.0).abs() < 1e-6);
        assert!((t.sample([0.75, 0.5])[0] - 1.0).abs() < 1e-6);
        // Halfway between the two centres, and across the wrap.
        assert!((t.sample([0.5, 0.5])[0] - 0.5).abs() < 1e-6);
        assert!((t.sample([0.0, 0.5])[0] - 0.5).abs() < 1e-6);
    }
}
