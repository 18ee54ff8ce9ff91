// Hard small blocks for the factorisation routes, used by the integration test
// `factor_paths_agree_on_hard_blocks` (through `common`, which `include!`s this file): integer
// patterns, rows spanning 10¹⁰, a diagonal, rank one, a single row, a tall block and an
// all-zero one.

/// The hard small blocks (`p × N`).
pub(crate) fn hard_small_blocks() -> Vec<faer::Mat<f64>> {
    use faer::Mat;
    vec![
        Mat::from_fn(6, 20, |i, j| ((i * 3 + j * 5) % 7) as f64),
        Mat::from_fn(6, 20, |i, j| {
            10f64.powi(i as i32 * 2 - 5) * (1.0 + ((i + j) % 3) as f64)
        }),
        Mat::from_fn(5, 12, |i, j| if i == j { 2.0 } else { 0.0 }),
        Mat::from_fn(7, 9, |_, j| j as f64),
        Mat::from_fn(1, 9, |_, j| j as f64 + 1.0),
        Mat::from_fn(30, 8, |i, j| ((i * j) % 5) as f64 - 2.0),
        Mat::zeros(4, 6),
    ]
}
