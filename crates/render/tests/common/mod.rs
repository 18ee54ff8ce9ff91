//! Shared helpers of the render tests: hand-built models, the GPU, the data folder.
#![allow(
    dead_code,
    unreachable_pub,
    reason = "a helper module shared by test binaries, each using a subset"
)]

use std::path::PathBuf;

use compress::{Block, Model};
use render::Gpu;

/// SplitMix64: a small, seedable generator (no extra dependency).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f64 {
        2.0 * self.f64() - 1.0
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
}

/// The GPU for a test: `None` (skip) only when `RELIGHT_NO_GPU=1`; no adapter is a failure.
pub fn gpu() -> Option<Gpu> {
    if render::gpu_tests_disabled() {
        eprintln!("RELIGHT_NO_GPU set: skipping GPU test");
        return None;
    }
    match Gpu::new_headless() {
        Ok(g) => Some(g),
        Err(e) => panic!("no GPU adapter (install lavapipe or set RELIGHT_NO_GPU=1): {e}"),
    }
}

/// An env map of the repository's `assets/envmaps`; panics with a clear message when it is
/// missing.
pub fn envmap(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/envmaps")
        .join(name);
    assert!(p.is_file(), "env map {} is missing", p.display());
    p
}

/// Random `rows × cols` matrix with orthonormal columns (Gram–Schmidt in f64), row-major f32.
pub fn orthonormal(rng: &mut Rng, rows: usize, cols: usize) -> Vec<f32> {
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(cols);
    while q.len() < cols {
        let mut v: Vec<f64> = (0..rows).map(|_| rng.sym()).collect();
        for _ in 0..2 {
            for u in &q {
                let d: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
            }
        }
        let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if n > 1e-6 {
            q.push(v.into_iter().map(|a| a / n).collect());
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for (c, col) in q.iter().enumerate() {
        for r in 0..rows {
            out[r * cols + c] = col[r] as f32;
        }
    }
    out
}

/// Options of a hand-built model.
pub struct Spec {
    pub width: u32,
    pub height: u32,
    pub cube: u32,
    pub n_global: u32,
    /// Block edge lengths to cycle through (rectangles tiling the image).
    pub block_sizes: Vec<(u32, u32)>,
    /// Largest local basis count (n_i is drawn in 0..=max_n, with 0 now and then).
    pub max_n: u32,
    /// Fraction of pixels that see the environment (mask 0).
    pub env_fraction: f64,
    pub seed: u64,
}

/// A model with the structure of a real one: random orthonormal V_g, rectangles of several
/// sizes with different n, random U and W, descending σ, and some environment pixels (which
/// the blocks' pixel lists skip).
pub fn random_model(s: &Spec) -> Model {
    let mut rng = Rng::new(s.seed);
    let lights = 6 * (s.cube * s.cube) as usize;
    let n_global = s.n_global as usize;
    let p = (s.width * s.height) as usize;
    let mut m = Model {
        width: s.width,
        height: s.height,
        cube: s.cube,
        n_global: s.n_global,
        tolerance: 0.05,
        method: "hand-built".into(),
        basis: orthonormal(&mut rng, lights, n_global),
        ..Default::default()
    };
    m.mask = (0..p)
        .map(|_| u8::from(rng.f64() >= s.env_fraction))
        .collect();
    m.albedo = (0..p)
        .map(|_| {
            [
                0.2 + 0.8 * rng.f64() as f32,
                0.2 + 0.8 * rng.f64() as f32,
                0.5,
            ]
        })
        .collect();
    m.normal = (0..p)
        .map(|_| {
            let v = [rng.sym(), rng.sym(), rng.sym()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-9);
            [(v[0] / n) as f32, (v[1] / n) as f32, (v[2] / n) as f32]
        })
        .collect();
    let mut y0 = 0;
    let mut which = 0;
    while y0 < s.height {
        let mut x0 = 0;
        let mut row_h = 1;
        while x0 < s.width {
            let (bw, bh) = s.block_sizes[which % s.block_sizes.len()];
            which += 1;
            let (w, h) = (bw.min(s.width - x0), bh.min(s.height - y0));
            row_h = row_h.max(h);
            let pixels: Vec<u32> = (y0..y0 + h)
                .flat_map(|y| (x0..x0 + w).map(move |x| y * s.width + x))
                .filter(|&px| m.mask[px as usize] != 0)
                .collect();
            let n = if rng.below(7) == 0 {
                0
            } else {
                1 + rng.below(s.max_n as u64) as u32
            };
            let b = Block {
                x0,
                y0,
                w,
                h,
                p: pixels.len() as u32,
                n,
                pixel_offset: m.pixels.len() as u64,
                u_offset: m.u.len() as u64,
                w_offset: m.w.len() as u64,
                sigma_offset: m.sigma.len() as u64,
            };
            m.pixels.extend(&pixels);
            for _ in 0..pixels.len() * n as usize {
                m.u.push(rng.sym() as f32 * 0.5);
            }
            for _ in 0..n as usize * n_global {
                m.w.push(rng.sym() as f32);
            }
            let mut sig = 1.0 + rng.f64();
            for _ in 0..n {
                m.sigma.push(sig as f32);
                sig *= 0.3 + 0.6 * rng.f64();
            }
            m.blocks.push(b);
            x0 += w;
        }
        y0 += row_h;
    }
    m
}

/// Largest absolute difference between two images and the peak of the reference.
pub fn max_err(gpu: &[[f32; 3]], cpu: &[[f64; 3]]) -> (f64, f64) {
    assert_eq!(gpu.len(), cpu.len());
    let mut err = 0.0f64;
    let mut peak = 0.0f64;
    for (g, c) in gpu.iter().zip(cpu) {
        for k in 0..3 {
            assert!(g[k].is_finite(), "non-finite GPU value {g:?}");
            err = err.max((g[k] as f64 - c[k]).abs());
            peak = peak.max(c[k].abs());
        }
    }
    (err, peak)
}
