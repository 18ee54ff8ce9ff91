//! Consistency checks of a [`Model`] before anything indexes into it, so that a damaged or
//! hand-made model is an error, never a panic or an out-of-bounds GPU read.

use compress::{Block, Model};

use crate::error::RenderError;

fn bad(msg: String) -> RenderError {
    RenderError::BadModel(msg)
}

fn check_finite(name: &str, v: &[f32]) -> Result<(), RenderError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(bad(format!("{name}[{i}] is {}", v[i]))),
        None => Ok(()),
    }
}

/// Checks lengths, offsets, pixel indices (each surface pixel in at most one block, with
/// `mask == 1`) and that every value is finite.
pub fn validate_model(m: &Model) -> Result<(), RenderError> {
    let p = m.width as u64 * m.height as u64;
    if p == 0 {
        return Err(bad(format!("empty image {}×{}", m.width, m.height)));
    }
    if m.cube == 0 || m.n_global == 0 {
        return Err(bad(format!("cube R = {}, N = {}", m.cube, m.n_global)));
    }
    let n_global = m.n_global as u64;
    let lights = m.lights() as u64;
    if !m.lit.is_empty() {
        if m.lit.len() as u64 != n_global
            || !m.basis.is_empty()
            || m.lit.windows(2).any(|w| w[0] >= w[1])
            || m.lit.iter().any(|&j| j as u64 >= lights)
        {
            return Err(bad(format!(
                "{} lit lights for N = {n_global} (basis {} floats): not N increasing texels \
                 below l = {lights} with an empty basis",
                m.lit.len(),
                m.basis.len()
            )));
        }
    } else if m.basis.len() as u64 != lights * n_global {
        return Err(bad(format!(
            "basis has {} floats, expected l·N = {}·{}",
            m.basis.len(),
            lights,
            n_global
        )));
    }
    for (name, len) in [
        ("albedo", m.albedo.len()),
        ("mask", m.mask.len()),
        ("normal", m.normal.len()),
    ] {
        if len as u64 != p {
            return Err(bad(format!("{name} has {len} entries for {p} pixels")));
        }
    }
    let mut owner = vec![false; p as usize];
    for (i, b) in m.blocks.iter().enumerate() {
        let (bp, bn) = (b.p as u64, b.n as u64);
        let ranges = [
            ("pixels", b.pixel_offset, bp, m.pixels.len()),
            ("u", b.u_offset, bp * bn, m.u.len()),
            ("w", b.w_offset, bn * n_global, m.w.len()),
            ("sigma", b.sigma_offset, bn, m.sigma.len()),
        ];
        for (name, off, len, have) in ranges {
            if off.checked_add(len).is_none_or(|end| end > have as u64) {
                return Err(bad(format!(
                    "block {i}: {name} range {off}+{len} exceeds {have}"
                )));
            }
        }
        for &px in &m.pixels[b.pixel_offset as usize..(b.pixel_offset + bp) as usize] {
            if px as u64 >= p {
                return Err(bad(format!("block {i}: pixel {px} outside the image")));
            }
            if m.mask[px as usize] == 0 {
                return Err(bad(format!(
                    "block {i}: pixel {px} has mask 0 (sees the environment)"
                )));
            }
            if std::mem::replace(&mut owner[px as usize], true) {
                return Err(bad(format!("pixel {px} belongs to more than one block")));
            }
        }
    }
    check_finite("basis", &m.basis)?;
    check_finite("u", &m.u)?;
    check_finite("w", &m.w)?;
    check_finite("sigma", &m.sigma)?;
    for (name, v) in [("albedo", &m.albedo), ("normal", &m.normal)] {
        if let Some(i) = v.iter().position(|x| x.iter().any(|c| !c.is_finite())) {
            return Err(bad(format!("{name}[{i}] is not finite: {:?}", v[i])));
        }
    }
    Ok(())
}

/// Per block, how many local bases to use: all of them for `None`; otherwise the smallest
/// `k_i ≤ n_i` whose discarded squared singular values stay within the fraction `accuracy`
/// of the block's total, `Σ_{m ≥ k_i} σ_m² ≤ accuracy · Σ_m σ_m²` (0 keeps every basis with
/// a non-zero σ, 1 keeps none). The model must have passed [`validate_model`].
pub fn keep_counts(m: &Model, accuracy: Option<f32>) -> Vec<u32> {
    keep_counts_of(&m.blocks, &m.sigma, accuracy)
}

/// [`keep_counts`] from a block table and its singular values.
pub fn keep_counts_of(blocks: &[Block], sigma: &[f32], accuracy: Option<f32>) -> Vec<u32> {
    blocks
        .iter()
        .map(|b| {
            let Some(f) = accuracy else { return b.n };
            let f = f.clamp(0.0, 1.0) as f64;
            let off = b.sigma_offset as usize;
            let s = &sigma[off..off + b.n as usize];
            let mut suffix = vec![0.0f64; s.len() + 1];
            for k in (0..s.len()).rev() {
                suffix[k] = suffix[k + 1] + (s[k] as f64) * (s[k] as f64);
            }
            let total = suffix[0];
            (0..=s.len())
                .find(|&k| suffix[k] <= f * total)
                .unwrap_or(s.len()) as u32
        })
        .collect()
}

/// Cost `Σ k_i (N + p_i)` in multiply-adds (per colour channel) of the blocks with `keep`
/// bases each.
pub fn cost_with_keep(blocks: &[Block], n_global: u32, keep: &[u32]) -> u64 {
    blocks
        .iter()
        .zip(keep)
        .map(|(b, &k)| k as u64 * (n_global as u64 + b.p as u64))
        .sum()
}
