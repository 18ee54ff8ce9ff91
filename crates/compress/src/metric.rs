//! The paper's cost model (§4.2, eqs. 19–23): what a block costs, how much of its
//! dimensionality its children keep (μ), and the d-metric that decides a split.

/// Cost of a block, paper eq. (19): `c = n (p + N)` multiply-adds per frame.
pub fn cost(n: usize, p: usize, n_global: usize) -> f64 {
    n as f64 * (p + n_global) as f64
}

/// `μ = Σ n_j / (r n)` (paper eq. 21): how much of the parent's dimensionality each of the `r`
/// children keeps; `None` for an all-zero parent (`n = 0`).
pub fn mu(n: usize, n_children: &[usize]) -> Option<f64> {
    if n == 0 || n_children.is_empty() {
        return None;
    }
    let sum: usize = n_children.iter().sum();
    Some(sum as f64 / (n_children.len() as f64 * n as f64))
}

/// The d-metric, paper eq. (23): `d = (1 − μ) n p + (1 − r μ) n N`, the cost saved by splitting
/// a block of `p` pixels and `n` vectors into `r = n_children.len()` equal children with
/// `n_j` vectors each. Split when `d > 0`. An all-zero block (`n = 0`) gives `d = 0`: it is never
/// split and costs nothing.
pub fn d_metric(n: usize, p: usize, n_children: &[usize], n_global: usize) -> f64 {
    let Some(mu) = mu(n, n_children) else {
        return 0.0;
    };
    let (n, p, r, big_n) = (n as f64, p as f64, n_children.len() as f64, n_global as f64);
    (1.0 - mu) * n * p + (1.0 - r * mu) * n * big_n
}

/// `c − c′` for children of any sizes `(n_j, p_j)` (partially masked blocks): eq. (22) with the
/// exact child costs. Equals [`d_metric`] when the children have `p / r` pixels each.
pub fn split_gain(n: usize, p: usize, children: &[(usize, usize)], n_global: usize) -> f64 {
    cost(n, p, n_global)
        - children
            .iter()
            .map(|&(nj, pj)| cost(nj, pj, n_global))
            .sum::<f64>()
}

/// The splits a method evaluated with the d-metric, and the μ they measured, for the report.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct SplitStats {
    /// Splits evaluated.
    pub splits_tried: usize,
    /// Splits taken (`d > 0`).
    pub splits_taken: usize,
    /// `Σ μ` over the evaluated splits with a non-zero parent.
    pub mu_sum: f64,
    /// Those splits.
    pub mu_count: usize,
}

impl SplitStats {
    /// Adds another part's counts.
    pub(crate) fn merge(&mut self, o: &SplitStats) {
        self.splits_tried += o.splits_tried;
        self.splits_taken += o.splits_taken;
        self.mu_sum += o.mu_sum;
        self.mu_count += o.mu_count;
    }

    /// Counts an evaluated split of a block of `n` vectors into children of `n_children`
    /// vectors (its μ, eq. 21, where the parent is not zero).
    pub(crate) fn tried(&mut self, n: usize, n_children: &[usize]) {
        self.splits_tried += 1;
        if let Some(m) = mu(n, n_children) {
            self.mu_sum += m;
            self.mu_count += 1;
        }
    }

    /// Mean μ over the evaluated splits.
    pub(crate) fn mean_mu(&self) -> Option<f64> {
        (self.mu_count > 0).then(|| self.mu_sum / self.mu_count as f64)
    }
}
