//! What to build: the method (adaptive quadtree or one of the paper's baselines) and its knobs.

use std::fmt;
use std::str::FromStr;

use crate::CompressError;

/// Compression method (DESIGN §5.5); `relight bake --method` spells them as in [`fmt::Display`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// Adaptive quadtree over the lit lights, blocks and ranks chosen to the image error under
    /// every probe light (`crate::image`): `image-adaptive`.
    #[default]
    ImageAdaptive,
    /// Adaptive quadtree split by the d-metric (paper eqs. 19–23, r = 4) to the Frobenius
    /// error `‖T − T̃‖/‖T‖`: `adaptive`.
    Adaptive,
    /// Global PCA: one block over all active pixels: `global`.
    Global,
    /// Fixed square blocks of B × B pixels (Nayar et al. 2004): `blocks:B`.
    Blocks(usize),
    /// Clustered PCA with K clusters (Sloan et al. 2003): `cpca:K`.
    Cpca(usize),
    /// Adaptive binary CPCA (paper §5.2, r = 2): `cpca-adaptive`.
    CpcaAdaptive,
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Method::ImageAdaptive => write!(f, "image-adaptive"),
            Method::Adaptive => write!(f, "adaptive"),
            Method::Global => write!(f, "global"),
            Method::Blocks(b) => write!(f, "blocks:{b}"),
            Method::Cpca(k) => write!(f, "cpca:{k}"),
            Method::CpcaAdaptive => write!(f, "cpca-adaptive"),
        }
    }
}

impl FromStr for Method {
    type Err = CompressError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            CompressError::Settings(format!(
                "unknown method {s:?}: expected image-adaptive, adaptive, global, blocks:B, cpca:K or cpca-adaptive"
            ))
        };
        let count = |v: &str| -> Result<usize, CompressError> {
            match v.parse::<usize>() {
                Ok(k) if k > 0 => Ok(k),
                _ => Err(CompressError::Settings(format!(
                    "method {s:?}: {v:?} is not a positive integer"
                ))),
            }
        };
        match s {
            "image-adaptive" => Ok(Method::ImageAdaptive),
            "adaptive" => Ok(Method::Adaptive),
            "global" => Ok(Method::Global),
            "cpca-adaptive" => Ok(Method::CpcaAdaptive),
            _ => match s.split_once(':') {
                Some(("blocks", v)) => Ok(Method::Blocks(count(v)?)),
                Some(("cpca", v)) => Ok(Method::Cpca(count(v)?)),
                _ => Err(bad()),
            },
        }
    }
}

/// Settings of [`crate::compress`]. `Default` gives the paper's setting (ε = 0.05, adaptive).
#[derive(Clone, Debug, PartialEq)]
pub struct CompressSettings {
    /// Tolerance ε on the relative Frobenius error `‖T − T̃‖_F / ‖T‖_F` (DESIGN §5.4).
    pub tolerance: f64,
    /// Energy fraction kept by the global basis; `None` = `1 − ε²/2` (half the error budget).
    pub energy: Option<f64>,
    /// Method.
    pub method: Method,
    /// Side of the square tiles rows are fetched in, and the quadtree's root block.
    pub tile: usize,
    /// Smallest block side the quadtree may split down to.
    pub min_block: usize,
    /// Rows in the stratified random sample the global basis is fitted to.
    pub sample_rows: usize,
    /// Seed of every random choice (sample, CPCA initialisation).
    pub seed: u64,
    /// Patch centres used to estimate μ (paper §5.1); 0 skips the estimate.
    pub mu_centres: usize,
    /// Sweeps of CPCA reassignment (Sloan et al. 2003 iterate "a few times").
    pub cpca_iterations: usize,
    /// Clusters adaptive binary CPCA starts from (paper §5.2: "usually 5–10").
    pub cpca_initial: usize,
    /// Default energy only: the sample grows (fourfold the first time from a first sample of
    /// at most 4096 rows, then doubling, see [`crate::FIRST_GROWTH`]) while the last growth moved N by more than this fraction
    /// ([`crate::N_STABLE`], 10 %); `f64::INFINITY` stops at the first sample that leaves the
    /// blocks their budget (faster, a costlier model).
    pub n_stable: f64,
}

impl Default for CompressSettings {
    fn default() -> Self {
        Self {
            tolerance: 0.05,
            energy: None,
            method: Method::Adaptive,
            tile: 64,
            min_block: 2,
            sample_rows: 4096,
            seed: 0x5eed,
            mu_centres: 4,
            cpca_iterations: 4,
            cpca_initial: 8,
            n_stable: crate::N_STABLE,
        }
    }
}

impl CompressSettings {
    /// Energy fraction the global basis keeps: `energy`, or `1 − ε²/2`.
    pub fn energy_fraction(&self) -> f64 {
        self.energy
            .unwrap_or(1.0 - self.tolerance * self.tolerance / 2.0)
    }

    pub(crate) fn validate(&self) -> Result<(), CompressError> {
        let bad = |m: String| Err(CompressError::Settings(m));
        if !(0.0..=1.0).contains(&self.tolerance) {
            return bad(format!("tolerance {} is not in [0, 1]", self.tolerance));
        }
        if self.n_stable.is_nan() || self.n_stable < 0.0 {
            return bad(format!("n_stable {} is not ≥ 0", self.n_stable));
        }
        if let Some(e) = self.energy.filter(|e| !(*e > 0.0 && *e <= 1.0)) {
            return bad(format!("energy {e} is not in (0, 1]"));
        }
        if self.tile == 0 || self.min_block == 0 {
            return bad("tile and min_block must be positive".into());
        }
        if self.sample_rows == 0 {
            return bad("sample_rows must be positive".into());
        }
        match self.method {
            Method::Blocks(0) | Method::Cpca(0) => {
                bad("block size and cluster count must be positive".into())
            }
            _ => Ok(()),
        }
    }
}

/// Progress of a running compression, handed to the caller's callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Stage: `global basis`, `mu estimate`, `tiles`, `clustering`, `finalize`.
    pub stage: &'static str,
    /// Units done in this stage.
    pub done: usize,
    /// Units in this stage.
    pub total: usize,
}
