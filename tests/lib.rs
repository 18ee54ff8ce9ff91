//! Shared helpers for the cross-crate tests: test data, dense bakes and f64 reconstructions.

use std::path::PathBuf;

/// The repository's `assets/` folder: `scenes/` and `envmaps/`, with their licences.
///
/// # Panics
/// When the folder is missing: these tests need the real data and must not silently pass.
pub fn assets_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets");
    assert!(
        dir.join("LICENSES.md").is_file(),
        "test data not found at {} (the repository's assets/ folder)",
        dir.display()
    );
    dir
}

/// Bakes the whole `T` of a scene into memory (small images only).
pub fn bake_dense(
    scene: &bake::Scene,
    settings: &bake::BakeSettings,
) -> anyhow::Result<(bake::Baker, compress::DenseSource)> {
    let baker = bake::Baker::new(scene, settings)?;
    let g = baker.gbuffer();
    let pixels = g.width as usize * g.height as usize;
    let lights = baker.cubemap().lights();
    let mut t = vec![0f32; pixels * lights];
    let all: Vec<u32> = (0..pixels as u32).collect();
    baker.rows(&all, &mut t)?;
    let dense = compress::DenseSource {
        width: g.width as usize,
        height: g.height as usize,
        lights,
        t,
        mask: g.mask.iter().map(|&m| m != 0).collect(),
    };
    Ok((baker, dense))
}

/// Settings for a small test bake.
pub fn small(width: u32, cube: usize) -> bake::BakeSettings {
    bake::BakeSettings {
        width,
        height: width,
        cube,
        ..Default::default()
    }
}

/// The compressed `T̃ = U_i W_i V_gᵀ` of every active pixel, in f64, row-major `P × l`
/// (rows of inactive pixels are zero).
pub fn reconstruct(model: &compress::Model) -> Vec<f64> {
    let l = model.lights();
    let n_g = model.n_global as usize;
    let pixels = model.width as usize * model.height as usize;
    let mut t = vec![0f64; pixels * l];
    for b in &model.blocks {
        let (p, n) = (b.p as usize, b.n as usize);
        for r in 0..p {
            let x = model.pixels[b.pixel_offset as usize + r] as usize;
            // y = U[r, :] W  (1 × N), then T̃ row = y V_gᵀ.
            let mut y = vec![0f64; n_g];
            for k in 0..n {
                let u = model.u[b.u_offset as usize + r * n + k] as f64;
                let w =
                    &model.w[b.w_offset as usize + k * n_g..b.w_offset as usize + (k + 1) * n_g];
                for (yi, wi) in y.iter_mut().zip(w) {
                    *yi += u * *wi as f64;
                }
            }
            let row = &mut t[x * l..(x + 1) * l];
            for (j, out) in row.iter_mut().enumerate() {
                let v = &model.basis[j * n_g..(j + 1) * n_g];
                *out = y.iter().zip(v).map(|(a, b)| a * *b as f64).sum();
            }
        }
    }
    t
}

/// `‖A − B‖_F / ‖B‖_F` over the active pixels of `model`.
pub fn rel_frobenius(model: &compress::Model, approx: &[f64], exact: &[f32]) -> f64 {
    let l = model.lights();
    let (mut num, mut den) = (0.0, 0.0);
    for (x, &m) in model.mask.iter().enumerate() {
        if m == 0 {
            continue;
        }
        for j in x * l..(x + 1) * l {
            let e = exact[j] as f64;
            num += (approx[j] - e).powi(2);
            den += e * e;
        }
    }
    (num / den).sqrt()
}

/// A compressed model of `scene` at `width`² pixels and cubemap `cube` (default settings), with
/// the G-buffer's albedo and normals filled in as `relight bake` does, and the dense T it came
/// from.
pub fn model_of(
    scene: &bake::Scene,
    width: u32,
    cube: usize,
) -> anyhow::Result<(compress::Model, compress::DenseSource)> {
    let (baker, dense) = bake_dense(scene, &small(width, cube))?;
    let (mut model, _) = compress::compress(
        &dense,
        &compress::CompressSettings::default(),
        &|_: compress::Progress| {},
    )?;
    model.albedo = baker.gbuffer().albedo.clone();
    model.normal = baker.gbuffer().normal.clone();
    Ok((model, dense))
}
