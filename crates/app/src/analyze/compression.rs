//! The compressions the analyses run on the scene's uncompressed T.

use compress::{CompressSettings, Method};

use super::Scene;

/// Further seeds [`compress_model`] tries when a factorisation does not converge.
const FACTORISATION_RETRIES: u64 = 3;

/// Compresses `dense` at `tolerance` with `method` (and `mu_centres` μ-estimate centres), with
/// the scene's albedo and normals attached when `dense` is the scene's own image.
pub(crate) fn compress_model(
    sc: &Scene,
    dense: &compress::DenseSource,
    tolerance: f64,
    method: Method,
    mu_centres: usize,
) -> Result<(compress::Model, compress::CompressReport), compress::CompressError> {
    let cs = CompressSettings {
        tolerance,
        method,
        mu_centres,
        ..Default::default()
    };
    // A factorisation that does not converge depends on the random sample (faer's thin SVD
    // fails on some blocks of some 256² bakes): retry with other seeds rather than lose the
    // point.
    let mut result = compress::compress(dense, &cs, &|_| {});
    for k in 1..=FACTORISATION_RETRIES {
        if !matches!(result, Err(compress::CompressError::Factorization { .. })) {
            break;
        }
        let retry = CompressSettings {
            seed: cs.seed.wrapping_add(k),
            ..cs.clone()
        };
        result = compress::compress(dense, &retry, &|_| {});
    }
    let (mut m, r) = result?;
    if dense.width * dense.height == sc.albedo.len() {
        m.albedo = sc.albedo.clone();
        m.normal = sc.normal.clone();
    }
    Ok((m, r))
}
