//! The error guarantee: measured ‖T − T̃‖_F/‖T‖_F ≤ ε for every method, equal to the reported one.

mod common;

use common::{measured_error, orthonormality_defect, structured};
use compress::{CompressSettings, Method, compress};

fn run(method: Method, tol: f64) -> anyhow::Result<()> {
    let src = structured(32, 32, 8, 40.0);
    let settings = CompressSettings {
        tolerance: tol,
        method,
        tile: 32,
        ..Default::default()
    };
    let (model, report) = compress(&src, &settings, &|_| {})?;
    let measured = measured_error(&src, &model);
    eprintln!(
        "{method} tol {tol}: N {} blocks {} cost/px {:.2} reported {:.6} measured {:.6} 2nd pass {}",
        report.n_global,
        report.blocks,
        report.cost_per_pixel,
        report.rel_error,
        measured,
        report.second_pass
    );
    assert!(
        measured <= tol * (1.0 + 1e-6),
        "{method}: measured {measured} > tolerance {tol}"
    );
    assert!(
        (measured - report.rel_error).abs() <= 1e-6 * tol.max(1e-3),
        "{method}: measured {measured} != reported {}",
        report.rel_error
    );
    assert_eq!(model.error.rel_error, report.rel_error);
    assert!(orthonormality_defect(&model) < 1e-5);
    assert!(report.cost_per_pixel < report.n_global as f64 + 1e-9 || method == Method::Global);
    Ok(())
}

#[test]
fn adaptive_meets_several_tolerances() -> anyhow::Result<()> {
    for tol in [0.01, 0.03, 0.05, 0.1, 0.3] {
        run(Method::Adaptive, tol)?;
    }
    Ok(())
}

#[test]
fn every_method_meets_the_tolerance() -> anyhow::Result<()> {
    for m in [
        Method::Global,
        Method::Blocks(4),
        Method::Blocks(8),
        Method::Cpca(12),
        Method::CpcaAdaptive,
    ] {
        run(m, 0.05)?;
    }
    Ok(())
}

/// Pixels outside the mask are never compressed, and the error is measured over active pixels.
#[test]
fn masked_pixels_are_left_out() -> anyhow::Result<()> {
    let mut src = structured(16, 16, 4, 30.0);
    src.mask = (0..256).map(|p| (p % 16) * (p / 16) % 5 != 1).collect();
    for method in [
        Method::Adaptive,
        Method::Blocks(4),
        Method::Cpca(4),
        Method::CpcaAdaptive,
        Method::Global,
    ] {
        let s = CompressSettings {
            method,
            tile: 16,
            ..Default::default()
        };
        let (m, r) = compress(&src, &s, &|_| {})?;
        let active = src.mask.iter().filter(|&&a| a).count();
        assert_eq!(m.active_pixels(), active);
        assert_eq!(m.blocks.iter().map(|b| b.p as usize).sum::<usize>(), active);
        assert!(m.pixels.iter().all(|&p| src.mask[p as usize]));
        assert!(common::measured_error(&src, &m) <= 0.05 + 1e-7);
        assert!(r.rel_error <= 0.05);
    }
    Ok(())
}

/// A small sample misjudges the budget; the bound still holds (via the exact re-truncation,
/// the second pass, or a retry with a larger sample), and an explicit energy that leaves no
/// budget is refused.
#[test]
fn small_samples_keep_the_guarantee() -> anyhow::Result<()> {
    let src = structured(32, 32, 6, 40.0);
    let (mut passes, mut retries) = (0, 0);
    for (sample_rows, energy) in [
        (24, None),
        (48, None),
        (96, None),
        (24, Some(0.99999)),
        (200, Some(0.9995)),
    ] {
        let s = CompressSettings {
            sample_rows,
            energy,
            tolerance: 0.05,
            tile: 16,
            ..Default::default()
        };
        match compress(&src, &s, &|_| {}) {
            Ok((m, r)) => {
                let e = measured_error(&src, &m);
                eprintln!(
                    "sample {sample_rows}: N {} est. loss {:.4} true {:.4} second pass {} retries {} error {e:.5}",
                    r.n_global,
                    r.global_loss_estimate / r.norm_t,
                    r.global_loss / r.norm_t,
                    r.second_pass,
                    r.sample_retries
                );
                assert!(e <= 0.05 * (1.0 + 1e-6));
                assert!((e - r.rel_error).abs() < 1e-7);
                passes += usize::from(r.second_pass);
                retries += r.sample_retries;
                assert!(energy.is_none() || r.sample_retries == 0);
            }
            Err(compress::CompressError::NoBlockBudget { global_rel, .. }) => {
                eprintln!("sample {sample_rows}: refused, global loss {global_rel}");
                assert!(energy.is_some(), "the default energy must not refuse");
                assert!(global_rel > 0.05);
            }
            Err(e) => return Err(e.into()),
        }
    }
    assert!(
        passes >= 1 && retries >= 1,
        "the fallbacks were not exercised"
    );
    Ok(())
}

/// The report serialises with the keys `relight bake --json` exposes, and progress covers the
/// stages in order.
#[test]
fn report_keys_and_progress() -> anyhow::Result<()> {
    let src = structured(16, 16, 4, 30.0);
    let stages = std::sync::Mutex::new(Vec::<&'static str>::new());
    let basis_rows = std::sync::Mutex::new(Vec::<(usize, usize)>::new());
    let progress = |p: compress::Progress| {
        let mut s = stages.lock().unwrap_or_else(|e| e.into_inner());
        if s.last() != Some(&p.stage) {
            s.push(p.stage);
        }
        assert!(p.done <= p.total);
        if p.stage == "global basis" {
            basis_rows.lock().unwrap().push((p.done, p.total));
        }
    };
    let (m, r) = compress(
        &src,
        &CompressSettings {
            tile: 16,
            ..Default::default()
        },
        &progress,
    )?;
    let v = serde_json::to_value(&r)?;
    for key in [
        "N",
        "method",
        "tolerance",
        "blocks",
        "cost_per_pixel",
        "cost_total",
        "rel_error",
        "global_pca_cost_per_pixel",
        "seconds",
        "estimate",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    for key in ["global_basis", "projection", "blocks", "total"] {
        assert!(v["seconds"].get(key).is_some(), "missing seconds.{key}");
    }
    assert!(
        v["estimate"].get("p_star").is_some() && v["estimate"].get("predicted_clusters").is_some()
    );
    assert_eq!(v["N"].as_u64(), Some(m.n_global as u64));
    assert_eq!(r.cost_total, m.cost_total());
    let s = stages.into_inner().unwrap_or_default();
    assert_eq!(s, ["global basis", "mu estimate", "tiles", "finalize"]);
    // The global basis counts sample rows, never backwards, and ends at the whole sample.
    let rows = basis_rows.into_inner().unwrap();
    assert!(rows.windows(2).all(|w| w[1].0 >= w[0].0), "{rows:?}");
    assert_eq!(
        rows.last(),
        Some(&(r.sample_rows, r.sample_rows)),
        "{rows:?}"
    );
    assert!(rows.len() > 2, "{rows:?}");
    Ok(())
}
