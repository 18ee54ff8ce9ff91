//! The built-in procedural sky: a smooth dome and ground with a sun disc whose energy is kept
//! exactly; it is the light when no `--env` is given, so nothing needs downloading.

use std::f64::consts::PI;

use cubemap::Cubemap;
use glam::DVec3;

use super::{DEFAULT_ENV_RES, Environment, Splat};

/// The built-in sky: a smooth sky dome and ground with a sun disc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyParams {
    /// Sun elevation above the horizon in degrees (≤ 0: no sun).
    pub sun_elevation_deg: f32,
    /// Sun azimuth in degrees: 0 towards −Z (the lat-long centre), 90 towards +X.
    pub sun_azimuth_deg: f32,
    /// Haze, 1 (clear) to 10 (hazy): whitens the horizon, widens the glow round the sun.
    pub turbidity: f32,
    /// Angular diameter of the sun disc in degrees.
    pub sun_size_deg: f32,
    /// The sun's irradiance at normal incidence (its radiance × its solid angle), so that
    /// changing its size keeps its brightness.
    pub sun_intensity: f32,
    /// Overall scale of the sky dome's radiance.
    pub sky_intensity: f32,
}

impl Default for SkyParams {
    fn default() -> Self {
        Self {
            sun_elevation_deg: 35.0,
            sun_azimuth_deg: 30.0,
            turbidity: 3.0,
            sun_size_deg: 0.53,
            sun_intensity: 4.0,
            sky_intensity: 1.0,
        }
    }
}

impl SkyParams {
    /// Unit direction towards the sun centre.
    pub fn sun_direction(&self) -> DVec3 {
        let (e, a) = (
            (self.sun_elevation_deg as f64).to_radians(),
            (self.sun_azimuth_deg as f64).to_radians(),
        );
        DVec3::new(e.cos() * a.sin(), e.sin(), -e.cos() * a.cos())
    }

    /// Solid angle of the sun disc, `2π (1 − cos α)` with `α` half the angular diameter.
    pub fn sun_solid_angle(&self) -> f64 {
        let alpha = (self.sun_size_deg as f64 * 0.5).to_radians();
        2.0 * PI * (1.0 - alpha.cos())
    }

    /// RGB energy of the sun (`∫ L dω` over its disc); zero below the horizon.
    pub fn sun_energy(&self) -> [f64; 3] {
        if self.sun_elevation_deg <= 0.0 || self.sun_size_deg <= 0.0 {
            return [0.0; 3];
        }
        let low = (1.0 - (self.sun_elevation_deg as f64).to_radians().sin()).powi(4);
        let haze = (self.turbidity as f64 / 10.0).clamp(0.0, 1.0);
        let tint = [
            1.0,
            1.0 - 0.35 * low * (0.5 + haze),
            1.0 - 0.7 * low * (0.5 + haze),
        ];
        tint.map(|t| t * self.sun_intensity as f64)
    }

    /// Radiance of the sky dome and ground along unit `d`, without the sun disc.
    pub fn sky_radiance(&self, d: DVec3) -> [f64; 3] {
        let haze = ((self.turbidity as f64 - 1.0) / 9.0).clamp(0.0, 1.0);
        let k = self.sky_intensity as f64;
        let y = d.y.clamp(-1.0, 1.0);
        let zenith = [0.18, 0.36, 0.85];
        let horizon = [0.75, 0.82, 0.95];
        let up = y.max(0.0);
        let tz = up.powf(0.45);
        let mut sky = [0.0; 3];
        for c in 0..3 {
            let base = horizon[c] * (1.0 - tz) + zenith[c] * tz;
            sky[c] = base * (1.0 - 0.5 * haze * (1.0 - up)) + 0.5 * haze * (1.0 - up) * 0.9;
        }
        if self.sun_elevation_deg > 0.0 {
            let cos_g = d.dot(self.sun_direction()).clamp(-1.0, 1.0);
            let gamma = cos_g.acos();
            let width = 0.12 + 0.25 * haze;
            let glow = (0.6 + 1.2 * haze) * (-gamma / width).exp() + 0.15 * (1.0 + cos_g * cos_g);
            for v in sky.iter_mut() {
                *v += glow * 0.5;
            }
        }
        let ground = [0.16, 0.15, 0.14];
        // Blend into the ground over a thin band below the horizon (no seam).
        let g = ((-y) / 0.03).clamp(0.0, 1.0);
        let mut out = [0.0; 3];
        for c in 0..3 {
            out[c] = k * (sky[c] * (1.0 - g) + ground[c] * g);
        }
        out
    }
}

/// The built-in procedural sky at [`DEFAULT_ENV_RES`]: each env texel averages the dome over
/// 4 × 4 sub-texel samples; the sun is splatted as 256 samples spread over its disc, so its
/// energy ([`SkyParams::sun_energy`]) is kept exactly.
pub fn sky_environment(p: &SkyParams) -> Environment {
    sky_environment_with_res(p, DEFAULT_ENV_RES)
}

/// [`sky_environment`] at a chosen env-cube resolution.
pub fn sky_environment_with_res(p: &SkyParams, res: usize) -> Environment {
    let cube = Cubemap::new(res.max(1));
    const SUB: usize = 4;
    let mut energy: Vec<[f64; 3]> = (0..cube.lights())
        .map(|j| {
            let mut acc = [0.0; 3];
            for a in 0..SUB {
                for b in 0..SUB {
                    let d = cube.sample_direction(
                        j,
                        (a as f64 + 0.5) / SUB as f64,
                        (b as f64 + 0.5) / SUB as f64,
                    );
                    let r = p.sky_radiance(d);
                    for c in 0..3 {
                        acc[c] += r[c];
                    }
                }
            }
            let s = cube.solid_angle(j) / (SUB * SUB) as f64;
            acc.map(|v| v * s)
        })
        .collect();
    let sun = p.sun_energy();
    if sun != [0.0; 3] {
        let mut splat = Splat::new(&cube);
        let dir = p.sun_direction();
        let alpha = (p.sun_size_deg as f64 * 0.5).to_radians();
        let (t1, t2) = dir.any_orthonormal_pair();
        // 16 rings × 16 sectors, equal-area on the disc.
        const RINGS: usize = 16;
        const SECTORS: usize = 16;
        let per = sun.map(|v| v / (RINGS * SECTORS) as f64);
        for ri in 0..RINGS {
            let rho = alpha * ((ri as f64 + 0.5) / RINGS as f64).sqrt();
            for si in 0..SECTORS {
                let phi = 2.0 * PI * (si as f64 + 0.5 * (ri % 2) as f64) / SECTORS as f64;
                let d =
                    (dir * rho.cos() + (t1 * phi.cos() + t2 * phi.sin()) * rho.sin()).normalize();
                splat.add(d, per);
            }
        }
        for (e, s) in energy.iter_mut().zip(&splat.acc) {
            for c in 0..3 {
                e[c] += s[c];
            }
        }
    }
    Environment::from_energy(cube, energy, "sky".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::lat_long_direction;
    use glam::DMat3;

    #[test]
    fn sky_keeps_sun_energy_and_dome_integral() {
        let p = SkyParams::default();
        let env = sky_environment_with_res(&p, 32);
        // Independent reference: fine midpoint quadrature of the dome plus the closed-form sun.
        let (w, h) = (1024usize, 512usize);
        let mut dome = [0.0; 3];
        for r in 0..h {
            let (t0, t1) = (PI * r as f64 / h as f64, PI * (r + 1) as f64 / h as f64);
            let dw = 2.0 * PI / w as f64 * (t0.cos() - t1.cos());
            for c in 0..w {
                let d =
                    lat_long_direction((c as f64 + 0.5) / w as f64, (r as f64 + 0.5) / h as f64);
                let v = p.sky_radiance(d);
                for k in 0..3 {
                    dome[k] += v[k] * dw;
                }
            }
        }
        let sun = p.sun_energy();
        assert!(sun[0] > 1.0);
        let total = env.total_energy();
        for k in 0..3 {
            let want = dome[k] + sun[k];
            assert!(
                (total[k] / want - 1.0).abs() < 2e-3,
                "{k}: {} vs {want}",
                total[k]
            );
        }
        let coarse = env.resampled(8).total_energy();
        for k in 0..3 {
            assert!((coarse[k] / total[k] - 1.0).abs() < 1e-12);
        }
        // The sun's energy ends up around the sun direction after projection.
        let cube = Cubemap::new(8);
        let l = env.project(&cube, DMat3::IDENTITY);
        let near: f64 = (0..cube.lights())
            .filter(|&j| cube.direction(j).dot(p.sun_direction()) > 0.9)
            .map(|j| l[j][0] * cube.solid_angle(j))
            .sum();
        assert!(near > sun[0], "{near} vs sun {}", sun[0]);
    }
}
