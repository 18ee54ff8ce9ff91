//! Image accuracy: the error of the relit image a person sees, measured under a set of probe
//! lights (docs/design.md §5).
//!
//! For a probe light `L` (monochrome radiance per cube texel) the reference image is
//! `b = T L` and the compressed one `b̃ = T̃ L`, over the surface pixels. Each pixel's error is
//! taken relative to its own brightness with a floor, `|b̃_x − b_x| / max(b_x, φ · mean b)`, so a
//! shadow is held to the same relative accuracy as a sunlit patch until it is darker than `φ`
//! of the mean ([`FLOOR`]). The image error of a probe is the RMS of that over the surface
//! pixels; the tolerance bounds it under every probe. The albedo multiplies `b` and `b̃` alike,
//! so it cancels from every pixel's relative error and is left out.

pub use crate::model::ImageAccuracy;

/// `φ`: pixels darker than this fraction of the image's mean are weighted as if they had this
/// brightness, so that the error of a near-black pixel stays finite.
pub const FLOOR: f64 = 0.1;

/// A named set of monochrome lights on the cube of `lights` texels, each a radiance per texel.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbeSet {
    /// Lights per probe, `l = 6 R²`.
    pub lights: usize,
    /// One name per probe, for reports.
    pub names: Vec<String>,
    /// `K × l`, row-major: probe `k`'s radiance at texel `j` is `radiance[k·l + j]`.
    pub radiance: Vec<f32>,
}

/// Why a probe set cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProbeError {
    /// No probe at all.
    #[error("the probe set is empty: the image error needs at least one probe light")]
    Empty,
    /// The radiance array does not hold `K × l` values.
    #[error("the probe set holds {values} values for {probes} probes of {lights} lights")]
    Shape {
        /// Values given.
        values: usize,
        /// Probes named.
        probes: usize,
        /// Lights per probe.
        lights: usize,
    },
    /// A radiance is NaN, infinite or negative.
    #[error(
        "probe '{name}' has radiance {value} at texel {texel}: not a finite, non-negative value"
    )]
    Radiance {
        /// The probe.
        name: String,
        /// The texel.
        texel: usize,
        /// The value.
        value: f32,
    },
    /// A probe that is black everywhere: its image is black and has no relative error.
    #[error("probe '{name}' is black everywhere")]
    Black {
        /// The probe.
        name: String,
    },
}

impl ProbeSet {
    /// A probe set, checked: at least one probe, `K × l` finite non-negative values, no black
    /// probe.
    pub fn new(lights: usize, names: Vec<String>, radiance: Vec<f32>) -> Result<Self, ProbeError> {
        if names.is_empty() {
            return Err(ProbeError::Empty);
        }
        if lights == 0 || radiance.len() != names.len() * lights {
            return Err(ProbeError::Shape {
                values: radiance.len(),
                probes: names.len(),
                lights,
            });
        }
        for (k, row) in radiance.chunks_exact(lights).enumerate() {
            if let Some(j) = row.iter().position(|v| !v.is_finite() || *v < 0.0) {
                return Err(ProbeError::Radiance {
                    name: names[k].clone(),
                    texel: j,
                    value: row[j],
                });
            }
            if row.iter().all(|&v| v == 0.0) {
                return Err(ProbeError::Black {
                    name: names[k].clone(),
                });
            }
        }
        Ok(Self {
            lights,
            names,
            radiance,
        })
    }

    /// Number of probes `K`.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether there is no probe (never true for a set made by [`ProbeSet::new`]).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Probe `k`'s radiance per texel.
    pub fn probe(&self, k: usize) -> &[f32] {
        &self.radiance[k * self.lights..(k + 1) * self.lights]
    }

    /// A fingerprint of the set (names and bits), for checkpoints and model headers.
    pub fn fingerprint(&self) -> u64 {
        let mut h = crc32fast::Hasher::new();
        h.update(&(self.lights as u64).to_le_bytes());
        for n in &self.names {
            h.update(n.as_bytes());
            h.update(&[0]);
        }
        let mut h2 = crc32fast::Hasher::new();
        for v in &self.radiance {
            h2.update(&v.to_bits().to_le_bytes());
        }
        (u64::from(h.finalize()) << 32) | u64::from(h2.finalize())
    }
}

/// The error of one relit image against its reference (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImageError {
    /// RMS over surface pixels of `|b̃ − b| / max(b, φ · mean b)`: the figure the tolerance bounds.
    pub rms: f64,
    /// The 95th percentile of the same per-pixel relative error.
    pub p95: f64,
    /// The largest per-pixel relative error.
    pub max: f64,
    /// `‖b̃ − b‖ / ‖b‖`, the plain relative error, for comparison.
    pub plain: f64,
}

/// The per-pixel denominators `max(b_x, φ · mean b)` of a reference image (`φ` = `floor`).
pub fn pixel_scales(reference: &[f64], floor: f64) -> Vec<f64> {
    let mean = reference.iter().sum::<f64>() / reference.len().max(1) as f64;
    let low = (floor * mean).max(f64::MIN_POSITIVE);
    reference.iter().map(|&b| b.max(low)).collect()
}

/// The error of `approx` against `reference` over the same surface pixels (see the module
/// doc; `floor` is `φ`, normally [`FLOOR`]). Non-finite values give a non-finite error.
pub fn image_error(reference: &[f64], approx: &[f64], floor: f64) -> ImageError {
    assert_eq!(reference.len(), approx.len(), "image sizes differ");
    if reference.is_empty() {
        return ImageError::default();
    }
    let scales = pixel_scales(reference, floor);
    let mut rel: Vec<f64> = reference
        .iter()
        .zip(approx)
        .zip(&scales)
        .map(|((&b, &a), &s)| ((a - b) / s).abs())
        .collect();
    let rms = (rel.iter().map(|r| r * r).sum::<f64>() / rel.len() as f64).sqrt();
    let (num, den) = reference
        .iter()
        .zip(approx)
        .fold((0.0, 0.0), |(n, d), (&b, &a)| {
            (n + (a - b) * (a - b), d + b * b)
        });
    let plain = if den > 0.0 { (num / den).sqrt() } else { 0.0 };
    let p95 = percentile(&mut rel, 0.95);
    let max = rel.iter().copied().fold(0.0, f64::max);
    ImageError {
        rms,
        p95,
        max,
        plain,
    }
}

/// The `q`-quantile of `v` (nearest rank; reorders `v`). NaN sorts last.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    let (_, x, _) = v.select_nth_unstable_by(rank, |a, b| a.total_cmp(b));
    *x
}

/// The worst and median image error over a set of probes, the accuracy a model reports.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ProbeErrors {
    /// Per probe, in the probe set's order.
    pub per_probe: Vec<ImageError>,
    /// The largest `rms` over the probes.
    pub worst: f64,
    /// The probe with the largest `rms`.
    pub worst_probe: usize,
    /// The median `rms` over the probes.
    pub median: f64,
    /// The largest `p95` over the probes.
    pub worst_p95: f64,
}

/// The index and value of the largest of per-probe errors, and their median (zeros for none).
fn worst_and_median(rms: &mut [f64]) -> (usize, f64, f64) {
    let (worst_probe, worst) = rms
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |a, (k, r)| if r > a.1 { (k, r) } else { a });
    let median = if rms.is_empty() {
        0.0
    } else {
        percentile(rms, 0.5)
    };
    (worst_probe, worst, median)
}

impl ProbeErrors {
    /// Summarises per-probe errors.
    pub fn new(per_probe: Vec<ImageError>) -> Self {
        let mut rms: Vec<f64> = per_probe.iter().map(|e| e.rms).collect();
        let (worst_probe, worst, median) = worst_and_median(&mut rms);
        let worst_p95 = per_probe.iter().map(|e| e.p95).fold(0.0, f64::max);
        Self {
            per_probe,
            worst,
            worst_probe,
            median,
            worst_p95,
        }
    }
}

impl ImageAccuracy {
    /// From each probe's summed squared relative error over `pixels` surface pixels.
    pub fn from_sums(sums: &[f64], pixels: usize, probes: &ProbeSet) -> Self {
        let mut rms: Vec<f64> = sums
            .iter()
            .map(|s| (s.max(0.0) / pixels.max(1) as f64).sqrt())
            .collect();
        let (worst_probe, worst, median) = worst_and_median(&mut rms);
        Self {
            worst,
            median,
            worst_probe: probes.names.get(worst_probe).cloned().unwrap_or_default(),
            probes: probes.len() as u32,
            fingerprint: probes.fingerprint(),
        }
    }
}

/// The model's image under the monochrome light `light` (a radiance per cube texel), without
/// albedo: `(U_i W_i V_gᵀ L)_x` per pixel in f64, 0 where `mask == 0`. The f64 reference of the
/// renderer's passes for one channel.
pub fn model_image(model: &crate::Model, light: &[f32]) -> Vec<f64> {
    let n = model.n_global as usize;
    let lg: Vec<f64> = if model.lit.is_empty() {
        (0..n)
            .map(|k| {
                light
                    .iter()
                    .enumerate()
                    .map(|(j, &r)| model.basis[j * n + k] as f64 * r as f64)
                    .sum()
            })
            .collect()
    } else {
        model
            .lit
            .iter()
            .map(|&j| light[j as usize] as f64)
            .collect()
    };
    let mut out = vec![0.0; model.width as usize * model.height as usize];
    for b in &model.blocks {
        let (p, nb) = (b.p as usize, b.n as usize);
        let c: Vec<f64> = (0..nb)
            .map(|i| {
                let w = &model.w[b.w_offset as usize + i * n..][..n];
                w.iter().zip(&lg).map(|(&w, &l)| w as f64 * l).sum()
            })
            .collect();
        for r in 0..p {
            let u = &model.u[b.u_offset as usize + r * nb..][..nb];
            let px = model.pixels[b.pixel_offset as usize + r] as usize;
            out[px] = u.iter().zip(&c).map(|(&u, &c)| u as f64 * c).sum();
        }
    }
    out
}

/// How much larger image steps are across the lines of a block grid than elsewhere: the mean
/// `|Δ log b|` between horizontally or vertically neighbouring surface pixels that straddle a
/// multiple of `period` pixels, over the mean of that between all other neighbours. About 1
/// for an image without block seams. `image` is row-major `width × height`; pixels with
/// `mask == 0` and steps between pixels darker than `dark` are left out.
pub fn seam_ratio(
    image: &[f64],
    mask: &[u8],
    width: usize,
    height: usize,
    period: usize,
    dark: f64,
) -> f64 {
    assert_eq!(image.len(), width * height);
    assert_eq!(mask.len(), width * height);
    let (mut on, mut n_on, mut off, mut n_off) = (0.0, 0usize, 0.0, 0usize);
    let mut step = |a: usize, b: usize, across: bool| {
        if mask[a] == 0 || mask[b] == 0 || image[a] <= dark || image[b] <= dark {
            return;
        }
        let s = (image[a].ln() - image[b].ln()).abs();
        if across {
            on += s;
            n_on += 1;
        } else {
            off += s;
            n_off += 1;
        }
    };
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if x + 1 < width {
                step(i, i + 1, (x + 1) % period == 0);
            }
            if y + 1 < height {
                step(i, i + width, (y + 1) % period == 0);
            }
        }
    }
    if n_on == 0 || n_off == 0 || off == 0.0 {
        return 1.0;
    }
    (on / n_on as f64) / (off / n_off as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floor_protects_dark_pixels_but_keeps_them_finite() {
        // A lit half at 1 and a shadow at 0.01: a 1 % error in the shadow counts as much as a
        // 1 % error in the light, until the shadow is darker than φ · mean.
        let reference = [1.0, 1.0, 0.2, 0.2];
        let mut approx = reference;
        approx[2] = 0.202;
        let e = image_error(&reference, &approx, FLOOR);
        assert!((e.max - 0.01).abs() < 1e-12, "{e:?}");
        let black = [1.0, 1.0, 0.0, 0.0];
        let e = image_error(&black, &[1.0, 1.0, 0.06, 0.0], FLOOR);
        // mean 0.5, floor 0.05: an absolute 0.06 is a relative 1.2.
        assert!((e.max - 1.2).abs() < 1e-12, "{e:?}");
        assert!(e.plain > 0.0 && e.rms.is_finite());
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&mut v, 0.95), 95.0);
        assert_eq!(percentile(&mut v, 0.5), 50.0);
        assert_eq!(percentile(&mut [3.0], 0.95), 3.0);
    }

    #[test]
    fn a_block_grid_of_offsets_shows_as_seams() {
        let (w, h) = (32, 32);
        let mask = vec![1u8; w * h];
        let smooth: Vec<f64> = (0..w * h)
            .map(|i| 1.0 + 0.01 * (i % w) as f64 + 0.013 * (i / w) as f64)
            .collect();
        let r = seam_ratio(&smooth, &mask, w, h, 8, 0.0);
        assert!((r - 1.0).abs() < 0.1, "{r}");
        let blocky: Vec<f64> = smooth
            .iter()
            .enumerate()
            .map(|(i, v)| {
                v * if ((i % w) / 8 + (i / w) / 8) % 2 == 0 {
                    1.05
                } else {
                    0.95
                }
            })
            .collect();
        assert!(seam_ratio(&blocky, &mask, w, h, 8, 0.0) > 3.0);
    }

    #[test]
    fn bad_probe_sets_are_refused_with_the_reason() {
        assert_eq!(ProbeSet::new(6, vec![], vec![]), Err(ProbeError::Empty));
        assert!(matches!(
            ProbeSet::new(6, vec!["a".into()], vec![1.0; 5]),
            Err(ProbeError::Shape { .. })
        ));
        let mut v = vec![1.0; 6];
        v[3] = f32::NAN;
        let e = ProbeSet::new(6, vec!["sun".into()], v).unwrap_err();
        assert!(
            e.to_string().contains("'sun'") && e.to_string().contains("texel 3"),
            "{e}"
        );
        assert!(matches!(
            ProbeSet::new(6, vec!["night".into()], vec![0.0; 6]),
            Err(ProbeError::Black { .. })
        ));
        let ok = ProbeSet::new(6, vec!["a".into(), "b".into()], vec![1.0; 12]).unwrap();
        assert_eq!(ok.len(), 2);
        let other = ProbeSet::new(6, vec!["a".into(), "b".into()], {
            let mut v = vec![1.0; 12];
            v[7] = 2.0;
            v
        })
        .unwrap();
        assert_ne!(ok.fingerprint(), other.fingerprint());
    }
}
