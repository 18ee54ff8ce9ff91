//! The probe lights that define a model's image accuracy (docs/design.md §5): what people
//! light with, as monochrome radiance on the bake's cube.
//!
//! - **Suns:** a 1° disc plus a dim sky (the built-in dome, without its sun, at a tenth of the
//!   sun's irradiance on a level surface), at [`SUNS`] directions stratified over the whole
//!   sphere: the sphere is cut into equal-area bands of `cos θ` and sectors of azimuth, and each
//!   cell gets one direction drawn with the set's seed.
//! - **Sky:** the built-in sky at four sun positions.
//! - **Env maps:** the maps in `assets/envmaps`, built into the binary, at four turns about +Y.
//!
//! Radiance is reduced to luminance (Rec. 709): T is monochrome, and an RGB light's image is
//! three such images whose relative errors are close to its luminance's.

use compress::accuracy::{ProbeError, ProbeSet};
use cubemap::Cubemap;
use glam::DMat3;

use crate::env::{Environment, SkyParams, decode_env_image, rotation, sky_environment};
use crate::{DEFAULT_ENV_RES, RenderError};

/// Sun directions in the set: 8 bands of `cos θ` × 8 sectors of azimuth.
pub const SUNS: usize = 64;

/// The seed of the sun directions a model's accuracy is defined by; tests draw others.
pub const DEFAULT_SEED: u64 = 0x5eed_2007;

/// Angular diameter of a probe sun, in degrees.
pub const SUN_SIZE_DEG: f32 = 1.0;

/// The dim sky under a probe sun: its irradiance on a level surface over the sun's at normal
/// incidence.
pub const SKY_FILL: f64 = 0.1;

/// The built-in sky's sun positions `(elevation, azimuth)` in degrees.
pub const SKY_SUNS: [(f32, f32); 4] = [(10.0, 30.0), (35.0, 30.0), (60.0, 150.0), (20.0, 250.0)];

/// Turns of each env map about +Y, in degrees.
pub const ENV_YAWS: [f64; 4] = [0.0, 90.0, 180.0, 270.0];

/// The env maps built into the binary: the repository's `assets/envmaps`.
const ENV_MAPS: [(&str, &[u8]); 4] = [
    (
        "spiaggia_di_mondello_1k.hdr",
        include_bytes!("../../../assets/envmaps/spiaggia_di_mondello_1k.hdr"),
    ),
    (
        "potsdamer_platz_1k.hdr",
        include_bytes!("../../../assets/envmaps/potsdamer_platz_1k.hdr"),
    ),
    (
        "studio_small_03_1k.hdr",
        include_bytes!("../../../assets/envmaps/studio_small_03_1k.hdr"),
    ),
    (
        "StageEnvLatLong.exr",
        include_bytes!("../../../assets/envmaps/StageEnvLatLong.exr"),
    ),
];

/// Which probes a set holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProbeKinds {
    /// Stratified suns with a dim sky.
    pub suns: bool,
    /// The built-in sky at [`SKY_SUNS`].
    pub sky: bool,
    /// The built-in env maps at [`ENV_YAWS`].
    pub env_maps: bool,
}

impl ProbeKinds {
    /// Every kind: the set a model's tolerance is defined by.
    pub const ALL: Self = Self {
        suns: true,
        sky: true,
        env_maps: true,
    };
    /// Suns only, for the fresh-direction checks of tests.
    pub const SUNS: Self = Self {
        suns: true,
        sky: false,
        env_maps: false,
    };
}

/// The probe set on `cube`: the `kinds` asked for, suns drawn with `seed`.
pub fn probe_set(cube: &Cubemap, kinds: ProbeKinds, seed: u64) -> Result<ProbeSet, RenderError> {
    let mut names = Vec::new();
    let mut radiance = Vec::new();
    let mut push = |name: String, l: Vec<[f64; 3]>| {
        names.push(name);
        radiance.extend(l.iter().map(|c| luminance(*c) as f32));
    };
    if kinds.suns {
        for (name, l) in suns(cube, seed) {
            push(name, l);
        }
    }
    if kinds.sky {
        for (elevation, azimuth) in SKY_SUNS {
            let sky = sky_environment(&SkyParams {
                sun_elevation_deg: elevation,
                sun_azimuth_deg: azimuth,
                ..SkyParams::default()
            });
            push(
                format!("sky, sun at {elevation}° elevation, {azimuth}° azimuth"),
                sky.project(cube, DMat3::IDENTITY),
            );
        }
    }
    if kinds.env_maps {
        for (file, bytes) in ENV_MAPS {
            let path = std::path::Path::new(file);
            let img = decode_env_image(bytes, path)?;
            let env = Environment::from_image(&img, DEFAULT_ENV_RES, path)?;
            for yaw in ENV_YAWS {
                push(
                    format!("{file}, yaw {yaw}°"),
                    env.project(cube, rotation(yaw, 0.0, 0.0)),
                );
            }
        }
    }
    ProbeSet::new(cube.lights(), names, radiance).map_err(probe_error)
}

fn probe_error(e: ProbeError) -> RenderError {
    RenderError::BadEnvironment {
        path: "probe set".into(),
        reason: e.to_string(),
    }
}

/// Rec. 709 luminance.
pub fn luminance(c: [f64; 3]) -> f64 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// The [`SUNS`] stratified sun probes, each a disc of [`SUN_SIZE_DEG`] with unit irradiance plus
/// the dim sky.
fn suns(cube: &Cubemap, seed: u64) -> Vec<(String, Vec<[f64; 3]>)> {
    // A zenith sun, turned to each direction: the same splat for every probe.
    let zenith = sky_environment(&SkyParams {
        sun_elevation_deg: 90.0,
        sun_size_deg: SUN_SIZE_DEG,
        sun_intensity: 1.0,
        sky_intensity: 0.0,
        ..SkyParams::default()
    });
    let dome = dim_sky(cube);
    let mut rng = SplitMix(seed);
    let (bands, sectors) = (8, SUNS / 8);
    let mut out = Vec::with_capacity(SUNS);
    for b in 0..bands {
        for s in 0..sectors {
            let z = -1.0 + 2.0 * (b as f64 + rng.unit()) / bands as f64;
            let azimuth = 360.0 * (s as f64 + rng.unit()) / sectors as f64;
            let elevation = z.clamp(-1.0, 1.0).asin().to_degrees();
            // R_y(azimuth) R_x(90° − elevation) takes +Y to the sun direction.
            let rot = rotation(azimuth, 90.0 - elevation, 0.0);
            let mut l = zenith.project(cube, rot);
            for (v, d) in l.iter_mut().zip(&dome) {
                for c in 0..3 {
                    v[c] += d[c];
                }
            }
            out.push((
                format!("sun at {elevation:.1}° elevation, {azimuth:.1}° azimuth"),
                l,
            ));
        }
    }
    out
}

/// The built-in dome without a sun, scaled to [`SKY_FILL`] irradiance on a level surface.
fn dim_sky(cube: &Cubemap) -> Vec<[f64; 3]> {
    let dome = sky_environment(&SkyParams {
        sun_elevation_deg: -90.0,
        ..SkyParams::default()
    });
    let l = dome.project(cube, DMat3::IDENTITY);
    let level: f64 = (0..cube.lights())
        .map(|j| luminance(l[j]) * cube.direction(j).y.max(0.0) * cube.solid_angle(j))
        .sum();
    let k = SKY_FILL / level.max(f64::MIN_POSITIVE);
    l.into_iter().map(|c| c.map(|v| v * k)).collect()
}

/// SplitMix64: a small, fixed generator, so a seed names the same directions everywhere.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_standard_set_has_every_kind_and_keeps_the_sun_energy() {
        let cube = Cubemap::new(8);
        let set = probe_set(&cube, ProbeKinds::ALL, DEFAULT_SEED).unwrap();
        assert_eq!(
            set.len(),
            SUNS + SKY_SUNS.len() + ENV_MAPS.len() * ENV_YAWS.len()
        );
        // Each sun probe holds its disc's unit energy plus the dim sky's.
        let sky: f64 = dim_sky(&cube)
            .iter()
            .zip(cube.solid_angles())
            .map(|(c, w)| luminance(*c) * w)
            .sum();
        for k in 0..SUNS {
            let e: f64 = set
                .probe(k)
                .iter()
                .zip(cube.solid_angles())
                .map(|(&v, w)| v as f64 * w)
                .sum();
            assert!((e - 1.0 - sky).abs() < 1e-4, "{k}: {e} vs {}", 1.0 + sky);
        }
    }

    #[test]
    fn suns_cover_both_hemispheres_and_the_seed_moves_them() {
        let cube = Cubemap::new(8);
        let a = suns(&cube, DEFAULT_SEED);
        let b = suns(&cube, DEFAULT_SEED + 1);
        assert_eq!(a.len(), SUNS);
        assert_ne!(a[0].0, b[0].0);
        let below = a.iter().filter(|(n, _)| n.contains(" -")).count();
        assert_eq!(below, SUNS / 2, "half the bands lie below the horizon");
    }
}
