//! A real block on which faer's thin SVD does not converge: the 224 × 147 projected block of a
//! 16 × 16 tile of the default scene at 512², R = 8 (`relight bake default --res 512 --cube 8
//! --method blocks:16` failed with "thin SVD did not converge"). It is tall and numerically of
//! rank 3. The factorisation must still succeed, through QR, with an exact spectrum.

use compress::factor::{FactorPath, factor};
use faer::Mat;

fn fixture() -> Mat<f64> {
    let b = include_bytes!("data/svd_nonconvergent_224x147.f32");
    let word = |k: usize| u32::from_le_bytes(b[4 * k..4 * k + 4].try_into().unwrap());
    let (p, n) = (word(0) as usize, word(1) as usize);
    assert_eq!((p, n), (224, 147));
    assert_eq!(b.len(), 8 + 4 * p * n);
    Mat::from_fn(p, n, |i, j| f32::from_bits(word(2 + i * n + j)) as f64)
}

#[test]
fn a_block_faer_cannot_svd_still_factors_exactly() {
    let x = fixture();
    // The fixture is only useful while it still defeats the direct route; say so if not.
    eprintln!("faer thin SVD converges: {}", x.thin_svd().is_ok());
    let s = factor(x.as_ref(), FactorPath::Svd).expect("the QR route factors the block");
    let (p, n) = (x.nrows(), x.ncols());
    assert_eq!(s.u.nrows(), p);
    assert_eq!(s.sigma.len(), n);
    assert!(s.sigma.iter().all(|v| v.is_finite() && *v >= 0.0));
    assert!(s.sigma.windows(2).all(|w| w[0] >= w[1]), "σ not sorted");
    // U has orthonormal columns to 1e-12.
    let g = s.u.transpose() * &s.u;
    let mut worst = 0f64;
    for i in 0..n {
        for j in 0..n {
            let e = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((g[(i, j)] - e).abs());
        }
    }
    assert!(worst < 1e-12, "UᵀU − I = {worst:e}");
    // The singular values are those of X: ‖Uᵀ X‖ row k = σ_k, Σ σ² = ‖X‖²_F, and the
    // rank-3 truncation leaves what the tails say.
    let w = s.u.transpose() * &x;
    for k in 0..n {
        let r = w.row(k).norm_l2();
        assert!(
            (r - s.sigma[k]).abs() <= 1e-12 * s.sigma[0],
            "σ_{k} = {} but ‖(UᵀX)_k‖ = {r}",
            s.sigma[k]
        );
    }
    let total: f64 = s.sigma.iter().map(|v| v * v).sum();
    let norm2 = x.norm_l2().powi(2);
    assert!((total - norm2).abs() <= 1e-12 * norm2);
    let rank = s.sigma.iter().filter(|&&v| v > 1e-9 * s.sigma[0]).count();
    assert_eq!(rank, 3, "the block is numerically rank 3");
    let residual = {
        let u3 = s.u.subcols(0, 3);
        let r = &x - u3 * (u3.transpose() * &x);
        r.norm_l2().powi(2)
    };
    assert!((residual - s.tails[3]).abs() <= 1e-12 * norm2 + 1e-9 * s.tails[3]);
}
