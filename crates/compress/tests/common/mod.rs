//! Shared helpers: synthetic transport matrices and an f64 reconstruction of a model.
#![allow(dead_code, reason = "each test binary uses a subset")]

use compress::{DenseSource, Model, TransportSource};

include!("hard_blocks.rs");

/// Unit direction of cubemap-like texel `j` of `l = 6 R²` (a deterministic spread over the
/// sphere; the exact cubemap geometry is irrelevant to compression).
pub(crate) fn light_dir(j: usize, l: usize) -> [f64; 3] {
    // Fibonacci sphere.
    let k = j as f64 + 0.5;
    let z = 1.0 - 2.0 * k / l as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = k * std::f64::consts::PI * (3.0 - 5f64.sqrt());
    [r * phi.cos(), r * phi.sin(), z]
}

/// A structured transport matrix: a glossy lobe around a normal that turns across the image,
/// times a cast-shadow step whose edge moves with position (locally low-dimensional, globally
/// high-dimensional), on `w × h` pixels and `l = 6 r²` lights.
pub(crate) fn structured(w: usize, h: usize, r: usize, shininess: f64) -> DenseSource {
    scene(w, h, r, shininess, false)
}

/// Like [`structured`], but the shadow and the glossy lobe cover only the left half of the
/// image; the right half is a smooth diffuse gradient (spatially varying complexity, the case
/// adaptive subdivision is for).
pub(crate) fn mixed(w: usize, h: usize, r: usize, shininess: f64) -> DenseSource {
    scene(w, h, r, shininess, true)
}

fn scene(w: usize, h: usize, r: usize, shininess: f64, mixed: bool) -> DenseSource {
    let l = 6 * r * r;
    let dirs: Vec<[f64; 3]> = (0..l).map(|j| light_dir(j, l)).collect();
    let mut t = vec![0.0f32; w * h * l];
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (
                (x as f64 + 0.5) / w as f64 - 0.5,
                (y as f64 + 0.5) / h as f64 - 0.5,
            );
            let n = {
                let (a, b) = (1.2 * u, 1.2 * v);
                let z = (1.0 - a * a - b * b).max(0.05).sqrt();
                let s = (a * a + b * b + z * z).sqrt();
                [a / s, b / s, z / s]
            };
            let edge = 0.6 * (3.0 * v).sin() + 0.8 * u;
            for j in 0..l {
                let d = dirs[j];
                let c = (n[0] * d[0] + n[1] * d[1] + n[2] * d[2]).max(0.0);
                let simple = mixed && x >= w / 2;
                let vis = if !simple && d[0] + 0.3 * d[1] > edge {
                    0.15
                } else {
                    1.0
                };
                let gloss = if simple { 0.0 } else { 0.4 * c.powf(shininess) };
                let val = (0.6 * c + gloss) * vis;
                t[(y * w + x) * l + j] = val as f32;
            }
        }
    }
    DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask: Vec::new(),
    }
}

/// `‖T − T̃‖_F / ‖T‖_F` over active pixels with `T̃ = U W V_gᵀ` rebuilt from the model in f64.
pub(crate) fn measured_error(src: &DenseSource, m: &Model) -> f64 {
    let (l, n) = (src.lights, m.n_global as usize);
    let mut approx = vec![0.0f64; src.width * src.height * l];
    for b in &m.blocks {
        let (p, k) = (b.p as usize, b.n as usize);
        // X̃ = U W (p × N), then X̃ V_gᵀ.
        for i in 0..p {
            let px = m.pixels[b.pixel_offset as usize + i] as usize;
            let mut xr = vec![0.0f64; n];
            for c in 0..k {
                let uc = m.u[b.u_offset as usize + i * k + c] as f64;
                for g in 0..n {
                    xr[g] += uc * m.w[b.w_offset as usize + c * n + g] as f64;
                }
            }
            for j in 0..l {
                let mut s = 0.0;
                for g in 0..n {
                    s += xr[g] * m.basis[j * n + g] as f64;
                }
                approx[px * l + j] = s;
            }
        }
    }
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for px in 0..src.width * src.height {
        if !src.mask.get(px).copied().unwrap_or(true) {
            continue;
        }
        for j in 0..l {
            let t = src.t[px * l + j] as f64;
            num += (t - approx[px * l + j]).powi(2);
            den += t * t;
        }
    }
    if den == 0.0 {
        num.sqrt()
    } else {
        (num / den).sqrt()
    }
}

/// Max |UᵀU − I| over the blocks of `m`.
pub(crate) fn orthonormality_defect(m: &Model) -> f64 {
    let mut worst = 0.0f64;
    for b in &m.blocks {
        let (p, k) = (b.p as usize, b.n as usize);
        for a in 0..k {
            for c in 0..k {
                let mut s = 0.0f64;
                for i in 0..p {
                    let o = b.u_offset as usize + i * k;
                    s += m.u[o + a] as f64 * m.u[o + c] as f64;
                }
                let want = if a == c { 1.0 } else { 0.0 };
                worst = worst.max((s - want).abs());
            }
        }
    }
    worst
}

/// A source that counts the rows asked for, per pixel: what the compression traces.
pub(crate) struct Counting<'a> {
    pub(crate) inner: &'a DenseSource,
    pub(crate) fetched: std::sync::Mutex<Vec<u32>>,
    /// How long each `rows` call takes at least, as a tracer's would: it holds concurrent
    /// callers inside the source long enough for any race between them to show.
    pub(crate) delay: std::time::Duration,
}

impl<'a> Counting<'a> {
    pub(crate) fn new(inner: &'a DenseSource) -> Self {
        Counting {
            inner,
            fetched: std::sync::Mutex::new(vec![0; inner.width * inner.height]),
            delay: std::time::Duration::ZERO,
        }
    }

    /// Rows asked for so far, in all.
    pub(crate) fn total(&self) -> usize {
        self.fetched
            .lock()
            .unwrap()
            .iter()
            .map(|&k| k as usize)
            .sum()
    }
}

impl TransportSource for Counting<'_> {
    fn width(&self) -> usize {
        self.inner.width
    }
    fn height(&self) -> usize {
        self.inner.height
    }
    fn lights(&self) -> usize {
        self.inner.lights
    }
    fn active(&self, pixel: usize) -> bool {
        self.inner.active(pixel)
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), compress::SourceError> {
        let mut f = self.fetched.lock().unwrap();
        for &p in pixels {
            f[p as usize] += 1;
        }
        drop(f);
        std::thread::sleep(self.delay);
        self.inner.rows(pixels, out)
    }
}
