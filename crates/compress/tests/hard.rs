//! Hard cases stay finite and exact; bad input is an error.

mod common;

use common::{measured_error, orthonormality_defect};
use compress::factor::{FactorPath, factor};
use compress::{CompressError, CompressSettings, DenseSource, Method, compress};

fn dense(w: usize, h: usize, r: usize, f: impl Fn(usize, usize) -> f32) -> DenseSource {
    let l = 6 * r * r;
    let t = (0..w * h * l).map(|i| f(i / l, i % l)).collect();
    DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask: Vec::new(),
    }
}

fn check(src: &DenseSource, s: &CompressSettings) -> anyhow::Result<compress::Model> {
    let (m, r) = compress(src, s, &|_| {})?;
    assert!(
        m.u.iter()
            .chain(&m.w)
            .chain(&m.basis)
            .chain(&m.sigma)
            .all(|v| v.is_finite())
    );
    let e = measured_error(src, &m);
    let slack = 2e-6;
    assert!(
        e <= s.tolerance + slack,
        "measured {e} > tolerance {}",
        s.tolerance
    );
    assert!(
        (e - r.rel_error).abs() <= slack,
        "measured {e} vs reported {}",
        r.rel_error
    );
    assert!(orthonormality_defect(&m) < 1e-5);
    Ok(m)
}

fn all_methods() -> Vec<Method> {
    vec![
        Method::Adaptive,
        Method::Global,
        Method::Blocks(2),
        Method::Cpca(3),
        Method::CpcaAdaptive,
    ]
}

#[test]
fn all_zero_blocks_cost_nothing() -> anyhow::Result<()> {
    // Left half black: its blocks have n = 0.
    let src = dense(8, 8, 2, |p, j| {
        if p % 8 < 4 {
            0.0
        } else {
            ((p * 7 + j * 3) % 11) as f32
        }
    });
    for method in all_methods() {
        let s = CompressSettings {
            method,
            tile: 8,
            tolerance: 0.05,
            ..Default::default()
        };
        let m = check(&src, &s)?;
        assert!(m.blocks.iter().map(|b| b.p).sum::<u32>() == 64);
        if matches!(method, Method::Adaptive | Method::Blocks(_)) {
            assert!(
                m.blocks.iter().any(|b| b.n == 0 && b.x0 == 0),
                "{method}: {:?}",
                m.blocks
            );
        }
    }
    // Entirely zero: N = 1, every block n = 0, error 0.
    let zero = dense(4, 4, 1, |_, _| 0.0);
    let (m, r) = compress(&zero, &CompressSettings::default(), &|_| {})?;
    assert_eq!(m.cost_total(), 0);
    assert_eq!(r.rel_error, 0.0);
    Ok(())
}

#[test]
fn single_pixel_blocks_and_images() -> anyhow::Result<()> {
    let one = dense(1, 1, 2, |_, j| 1.0 + j as f32);
    for method in all_methods() {
        let m = check(
            &one,
            &CompressSettings {
                method,
                tolerance: 0.01,
                ..Default::default()
            },
        )?;
        assert_eq!(m.blocks.len(), 1);
        assert_eq!(m.blocks[0].p, 1);
    }
    let strip = dense(5, 1, 2, |p, j| {
        ((p + 1) * (j % 5 + 1)) as f32 + (p * j % 3) as f32
    });
    let m = check(
        &strip,
        &CompressSettings {
            tolerance: 0.001,
            min_block: 1,
            ..Default::default()
        },
    )?;
    assert!(!m.blocks.is_empty());
    Ok(())
}

#[test]
fn rank_one_and_identical_rows() -> anyhow::Result<()> {
    let rank1 = dense(8, 8, 2, |p, j| {
        (1.0 + p as f32 * 0.25) * (j as f32 * 0.3).sin().abs()
    });
    let same = dense(8, 8, 2, |_, j| (j as f32 * 0.7).cos() + 2.0);
    for src in [&rank1, &same] {
        for method in all_methods() {
            let m = check(
                src,
                &CompressSettings {
                    method,
                    tolerance: 1e-3,
                    tile: 8,
                    ..Default::default()
                },
            )?;
            assert_eq!(m.n_global, 1);
            assert!(m.blocks.iter().all(|b| b.n <= 1));
        }
    }
    Ok(())
}

#[test]
fn entries_spanning_ten_orders_of_magnitude() -> anyhow::Result<()> {
    let src = dense(8, 8, 2, |p, j| {
        let scale = 10f32.powi((p % 11) as i32 - 5);
        scale * (1.0 + ((p * 5 + j * 7) % 13) as f32)
    });
    for method in all_methods() {
        check(
            &src,
            &CompressSettings {
                method,
                tolerance: 1e-3,
                tile: 8,
                ..Default::default()
            },
        )?;
    }
    Ok(())
}

#[test]
fn equal_singular_values() -> anyhow::Result<()> {
    // 16 pixels, 24 lights, row p = e_p: every singular value is 1.
    let src = dense(4, 4, 2, |p, j| if p == j { 1.0 } else { 0.0 });
    for method in all_methods() {
        for tol in [0.3, 0.6] {
            check(
                &src,
                &CompressSettings {
                    method,
                    tolerance: tol,
                    tile: 4,
                    ..Default::default()
                },
            )?;
        }
    }
    Ok(())
}

#[test]
fn tolerance_zero_is_lossless_and_one_is_free() -> anyhow::Result<()> {
    let src = common::structured(8, 8, 2, 20.0);
    for method in all_methods() {
        let m = check(
            &src,
            &CompressSettings {
                method,
                tolerance: 0.0,
                tile: 8,
                ..Default::default()
            },
        )?;
        assert!(m.error.rel_error == 0.0 || m.error.rel_error < 1e-6);
        let m1 = check(
            &src,
            &CompressSettings {
                method,
                tolerance: 1.0,
                tile: 8,
                ..Default::default()
            },
        )?;
        assert_eq!(m1.cost_total(), 0, "{method}: tolerance 1 needs no basis");
    }
    Ok(())
}

#[test]
fn non_finite_input_is_an_error() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let src = dense(4, 4, 1, |p, j| {
            if p == 9 && j == 3 {
                bad
            } else {
                1.0 + j as f32
            }
        });
        for sample_rows in [1, 2048] {
            let s = CompressSettings {
                sample_rows,
                ..Default::default()
            };
            match compress(&src, &s, &|_| {}) {
                Err(CompressError::NonFinite {
                    pixel: 9, light: 3, ..
                }) => {}
                other => panic!(
                    "expected NonFinite at pixel 9, got {:?}",
                    other.map(|r| r.1.rel_error)
                ),
            }
        }
    }
}

#[test]
fn energy_leaving_no_budget_is_refused() {
    let src = common::structured(16, 16, 2, 20.0);
    let s = CompressSettings {
        energy: Some(0.5),
        tolerance: 0.05,
        ..Default::default()
    };
    assert!(matches!(
        compress(&src, &s, &|_| {}),
        Err(CompressError::NoBlockBudget { .. })
    ));
    let bad = CompressSettings {
        tolerance: 1.5,
        ..Default::default()
    };
    assert!(matches!(
        compress(&src, &bad, &|_| {}),
        Err(CompressError::Settings(_))
    ));
}

#[test]
fn method_names_round_trip() -> anyhow::Result<()> {
    for m in all_methods()
        .into_iter()
        .chain([Method::Blocks(16), Method::Cpca(200)])
    {
        assert_eq!(m.to_string().parse::<Method>()?, m);
    }
    assert_eq!("blocks:16".parse::<Method>()?, Method::Blocks(16));
    for bad in ["blocks:0", "cpca:", "cpca:x", "pca", ""] {
        assert!(bad.parse::<Method>().is_err(), "{bad}");
    }
    Ok(())
}

/// Gram/eigen and thin SVD routes agree on the hard shapes, and U stays orthonormal.
#[test]
fn factor_paths_agree_on_hard_blocks() -> anyhow::Result<()> {
    for x in &common::hard_small_blocks() {
        let a = factor(x.as_ref(), FactorPath::Gram)?;
        let b = factor(x.as_ref(), FactorPath::Svd)?;
        let top = b.sigma.first().copied().unwrap_or(0.0);
        for k in 0..a.sigma.len().min(b.sigma.len()) {
            assert!(
                (a.sigma[k] - b.sigma[k]).abs() <= 1e-9 * top.max(1e-300),
                "σ{k}: {} vs {}",
                a.sigma[k],
                b.sigma[k]
            );
        }
        assert!(
            (a.energy() - x.squared_norm_l2()).abs() <= 1e-12 * x.squared_norm_l2().max(1e-300)
        );
        for s in [&a, &b] {
            let g = s.u.transpose() * &s.u;
            for i in 0..g.nrows() {
                for j in 0..g.ncols() {
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((g[(i, j)] - want).abs() < 1e-12);
                }
            }
            // Keeping everything reconstructs exactly.
            let n = s.sigma.len();
            let w = s.coefficients(x.as_ref(), n);
            let back = s.u.as_ref().subcols(0, n) * &w;
            assert!((&back - x).norm_max() <= 1e-12 * x.norm_max().max(1e-300));
        }
    }
    Ok(())
}
