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
