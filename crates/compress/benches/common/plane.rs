//! The procedural scene of the compression benches: a ground plane under a cubemap, Lambert
//! plus a Phong lobe on the left half, cast shadows of three floating spheres, and a masked-out
//! corner.

use compress::{SourceError, TransportSource};
use rayon::prelude::*;

/// The plane seen from above at `res × res` pixels, lit by a cubemap of `6 R²` texels.
pub(crate) struct Plane {
    res: usize,
    dirs: Vec<[f64; 3]>,
    solid: Vec<f64>,
}

const SPHERES: [([f64; 3], f64); 3] = [
    ([-0.6, 0.5, 0.2], 0.45),
    ([0.8, 0.35, -0.5], 0.3),
    ([0.2, 0.25, 0.9], 0.22),
];

impl Plane {
    /// The scene at `res × res` pixels and cubemap resolution `cube`.
    pub(crate) fn new(res: usize, cube: usize) -> Plane {
        let mut dirs = Vec::new();
        let mut solid = Vec::new();
        for face in 0..6 {
            for v in 0..cube {
                for u in 0..cube {
                    let a = 2.0 * (u as f64 + 0.5) / cube as f64 - 1.0;
                    let b = 2.0 * (v as f64 + 0.5) / cube as f64 - 1.0;
                    let d = match face {
                        0 => [1.0, -b, -a],
                        1 => [-1.0, -b, a],
                        2 => [a, 1.0, b],
                        3 => [a, -1.0, -b],
                        4 => [a, -b, 1.0],
                        _ => [-a, -b, -1.0],
                    };
                    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    dirs.push([d[0] / n, d[1] / n, d[2] / n]);
                    let r2 = 1.0 + a * a + b * b;
                    solid.push((2.0 / cube as f64).powi(2) / (r2 * r2.sqrt()));
                }
            }
        }
        Plane { res, dirs, solid }
    }

    fn row(&self, pixel: usize, out: &mut [f32]) {
        let (x, y) = (pixel % self.res, pixel / self.res);
        let px = 4.0 * ((x as f64 + 0.5) / self.res as f64 - 0.5);
        let pz = 4.0 * ((y as f64 + 0.5) / self.res as f64 - 0.5);
        let p = [px, 0.0, pz];
        let cam = [0.0, 5.0, 3.0];
        let v = {
            let d = [cam[0] - p[0], cam[1] - p[1], cam[2] - p[2]];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            [d[0] / n, d[1] / n, d[2] / n]
        };
        let refl = [-v[0], v[1], -v[2]];
        let glossy = x < self.res / 2;
        for (j, o) in out.iter_mut().enumerate() {
            let w = self.dirs[j];
            let cos = w[1];
            if cos <= 0.0 {
                *o = 0.0;
                continue;
            }
            let blocked = SPHERES.iter().any(|&(c, r)| {
                let oc = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
                let b = oc[0] * w[0] + oc[1] * w[1] + oc[2] * w[2];
                let cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r;
                b < 0.0 && b * b > cc
            });
            if blocked {
                *o = 0.0;
                continue;
            }
            let mut f = 0.7 / std::f64::consts::PI;
            if glossy {
                let rc = (refl[0] * w[0] + refl[1] * w[1] + refl[2] * w[2]).max(0.0);
                f += 0.3 * 32.0 / (2.0 * std::f64::consts::PI) * rc.powi(30);
            }
            *o = (f * cos * self.solid[j]) as f32;
        }
    }
}

impl TransportSource for Plane {
    fn width(&self) -> usize {
        self.res
    }
    fn height(&self) -> usize {
        self.res
    }
    fn lights(&self) -> usize {
        self.dirs.len()
    }
    fn active(&self, pixel: usize) -> bool {
        let (x, y) = (pixel % self.res, pixel / self.res);
        // The top-right corner sees the sky directly.
        !(x > self.res * 3 / 4 && y < self.res / 8)
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), SourceError> {
        let l = self.dirs.len();
        out.par_chunks_mut(l)
            .zip(pixels.par_iter())
            .for_each(|(o, &p)| self.row(p as usize, o));
        Ok(())
    }
}
