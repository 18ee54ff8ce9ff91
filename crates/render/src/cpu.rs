//! f64 CPU twins of the GPU passes (the references in tests, and `relight render --cpu`).
//!
//! Pass 1 [`project_light`]: `L = project(env, R)`, `L_g = V_gᵀ L` (N × 3). Pass 2
//! [`block_coeffs`]: `c_i = W_i[..k_i] L_g` (k_i × 3). Pass 3 [`pixels`]:
//! `B_x = a_x ⊙ Σ_{k<k_i} U_i[x, k] c_i[k]` for surface pixels and `L(Rᵀ v_x)` for pixels that
//! see the environment. Model values are read as stored (f32) and everything else is f64.

use compress::Model;
use cubemap::Cubemap;
use glam::{DMat3, DVec3};

use crate::FrameParams;
use crate::env::Environment;
use crate::error::RenderError;
use crate::validate::{keep_counts, validate_model};

/// Pass 1: `L_g = V_gᵀ L` for the environment turned by `rot`, `N × 3`.
pub fn project_light(model: &Model, env: &Environment, rot: DMat3) -> Vec<[f64; 3]> {
    let cube = Cubemap::new(model.cube as usize);
    let l = env.project(&cube, rot);
    let n = model.n_global as usize;
    if !model.lit.is_empty() {
        // `V_g` selects the lit lights.
        return model.lit.iter().map(|&j| l[j as usize]).collect();
    }
    let mut lg = vec![[0.0; 3]; n];
    for (j, lj) in l.iter().enumerate() {
        let row = &model.basis[j * n..(j + 1) * n];
        for (k, &v) in row.iter().enumerate() {
            for c in 0..3 {
                lg[k][c] += v as f64 * lj[c];
            }
        }
    }
    lg
}

/// Pass 2: `c_i = W_i L_g` over the first `keep[i]` rows of each block.
pub fn block_coeffs(model: &Model, lg: &[[f64; 3]], keep: &[u32]) -> Vec<Vec<[f64; 3]>> {
    let n = model.n_global as usize;
    model
        .blocks
        .iter()
        .zip(keep)
        .map(|(b, &k)| {
            (0..k as usize)
                .map(|r| {
                    let off = b.w_offset as usize + r * n;
                    let mut acc = [0.0; 3];
                    for (m, &w) in model.w[off..off + n].iter().enumerate() {
                        for c in 0..3 {
                            acc[c] += w as f64 * lg[m][c];
                        }
                    }
                    acc
                })
                .collect()
        })
        .collect()
}

/// Pass 3: the linear image, `width · height` pixels (`i · width + j`).
pub fn pixels(
    model: &Model,
    env: &Environment,
    rot: DMat3,
    coeffs: &[Vec<[f64; 3]>],
    keep: &[u32],
) -> Vec<[f64; 3]> {
    let p = model.width as usize * model.height as usize;
    let mut out = vec![[0.0; 3]; p];
    for (i, m) in model.mask.iter().enumerate() {
        if *m == 0 {
            let v = model.normal[i];
            let d = DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            out[i] = env.radiance(rot.transpose() * d);
        }
    }
    for ((b, c), &k) in model.blocks.iter().zip(coeffs).zip(keep) {
        let (n, k) = (b.n as usize, k as usize);
        for q in 0..b.p as usize {
            let px = model.pixels[b.pixel_offset as usize + q] as usize;
            let row = &model.u[b.u_offset as usize + q * n..][..k];
            let mut acc = [0.0; 3];
            for (r, &u) in row.iter().enumerate() {
                for ch in 0..3 {
                    acc[ch] += u as f64 * c[r][ch];
                }
            }
            let a = model.albedo[px];
            out[px] = [
                a[0] as f64 * acc[0],
                a[1] as f64 * acc[1],
                a[2] as f64 * acc[2],
            ];
        }
    }
    out
}

/// The whole frame in f64: validation, then the three passes (no tone map).
pub fn render(
    model: &Model,
    env: &Environment,
    params: &FrameParams,
) -> Result<Vec<[f64; 3]>, RenderError> {
    validate_model(model)?;
    params.check()?;
    let rot = params.rotation();
    let keep = keep_counts(model, params.accuracy);
    let lg = project_light(model, env, rot);
    let coeffs = block_coeffs(model, &lg, &keep);
    Ok(pixels(model, env, rot, &coeffs, &keep))
}
