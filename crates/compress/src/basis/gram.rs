//! The light Gram matrix `FᵀF` of the fitted sample rows: the operator whose leading
//! eigenvectors are the global basis.
//!
//! Lights that no sampled row reaches are zero columns of every row, so the Gram is kept on
//! the lit lights alone ([`LightGram::support`]), exactly. It is accumulated batch by batch
//! from f32 products summed in f64 (`l²/2` flops per row, so a larger sample only pays for its
//! new rows). Above [`crate::LIGHT_GRAM_MAX`] lights its `l²` f64 would not fit, and the fitted
//! rows themselves are kept and applied as `Fᵀ (F Q)`.

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef};
use rayon::prelude::*;

use crate::basis::sample::Batch;
use crate::dense::{add_gram_product, col_slice, col_slice_mut, gather_cols, matmul, par};

/// The fitted rows, as their light Gram or as the rows themselves.
enum Fitted {
    /// Lower triangle of `FᵀF` on the lit lights (in the order of [`LightGram::support`]),
    /// accumulated in f64: the other rows and columns of `FᵀF` are zero.
    Gram(Mat<f64>),
    /// Batches of fitted rows (`rows × l` each).
    Rows(Vec<Mat<f64>>),
}

/// The fitted rows' operator `FᵀF` on the lights some sampled row reaches.
pub(crate) struct LightGram {
    fitted: Fitted,
    /// Whether some sampled row (fitted or held out) reaches each light.
    lit: Vec<bool>,
}

impl LightGram {
    /// No row yet, for `lights` lights: a Gram matrix up to `gram_max` lights, else the rows.
    pub(crate) fn new(lights: usize, gram_max: usize) -> LightGram {
        let fitted = if lights <= gram_max {
            Fitted::Gram(Mat::zeros(0, 0))
        } else {
            Fitted::Rows(Vec::new())
        };
        LightGram {
            fitted,
            lit: vec![false; lights],
        }
    }

    /// Whether the fitted rows are held as their Gram matrix.
    pub(crate) fn is_gram(&self) -> bool {
        matches!(self.fitted, Fitted::Gram(_))
    }

    /// The Gram's lower triangle, where the rows are held that way.
    pub(crate) fn lower(&self) -> Option<MatRef<'_, f64>> {
        match &self.fitted {
            Fitted::Gram(g) => Some(g.as_ref()),
            Fitted::Rows(_) => None,
        }
    }

    /// The lit lights, ascending.
    pub(crate) fn support(&self) -> Vec<usize> {
        (0..self.lit.len()).filter(|&j| self.lit[j]).collect()
    }

    /// How many lights are lit.
    pub(crate) fn lit_count(&self) -> usize {
        self.lit.iter().filter(|&&x| x).count()
    }

    /// Marks the lights `cols` (ascending) lit, moving the Gram to the larger support (its new
    /// rows and columns are zero).
    pub(crate) fn reach(&mut self, cols: &[usize]) {
        if cols.iter().all(|&j| self.lit[j]) {
            return;
        }
        let l = self.lit.len();
        let old = self.support();
        for &j in cols {
            self.lit[j] = true;
        }
        let support = self.support();
        if let Fitted::Gram(g) = &mut self.fitted {
            let pos = positions(&support, l);
            // Old entry `(io, jo)` of the lower triangle goes to `(at[io], at[jo])`.
            let at: Vec<usize> = old.iter().map(|&i| pos[i]).collect();
            *g = grown_lower(g.as_ref(), &at, support.len());
        }
    }

    /// Adds a batch's fitted rows on the Gram route: `fa` are the rows on their lights `cols`
    /// (ascending, all lit), in f32 and scaled so that `unscale · faᵀfa` is their Gram (see
    /// [`add_gram_f32`]).
    pub(crate) fn add_scaled(&mut self, fa: MatRef<'_, f32>, cols: &[usize], unscale: f64) {
        let lit_pos =
            (cols.len() != self.lit_count()).then(|| positions(&self.support(), self.lit.len()));
        if let Fitted::Gram(g) = &mut self.fitted {
            // The batch's Gram on its own lights, added into the lit Gram at their positions
            // (ascending, so its lower triangle lands in the lower triangle).
            let at: Vec<usize> = match &lit_pos {
                Some(pos) => cols.iter().map(|&j| pos[j]).collect(),
                None => (0..cols.len()).collect(),
            };
            add_gram_f32(g.as_mut(), fa, unscale, &at);
        }
    }

    /// Keeps a batch's fitted rows (`rows × l`) on the route that holds the rows.
    pub(crate) fn add_rows(&mut self, rows: Mat<f64>) {
        if let Fitted::Rows(batches) = &mut self.fitted {
            batches.push(rows);
        }
    }

    /// The operator on the lit lights (as an f64 matrix, symmetric from the lower triangle the
    /// Gram updates accumulate); `None` when the fitted rows are kept instead.
    pub(crate) fn operator(&self) -> Option<Mat<f64>> {
        let g = self.lower()?;
        let mut op = Mat::<f64>::zeros(g.nrows(), g.nrows());
        fill_symmetric(g, op.as_mut(), |x| x);
        Some(op)
    }

    /// `A[s, s] Q` for `A = FᵀF` (plus `HᵀH` of the batches `held` where given) on the lit
    /// lights `s = support`, with `q` given on them; `op` is [`Self::operator`].
    pub(crate) fn apply(
        &self,
        op: Option<&Mat<f64>>,
        support: &[usize],
        q: MatRef<'_, f64>,
        held: Option<&[Batch]>,
    ) -> Mat<f64> {
        let mut y = match (op, &self.fitted) {
            (Some(g), _) => matmul(g.as_ref(), q),
            (None, Fitted::Rows(batches)) => {
                let mut y = Mat::<f64>::zeros(q.nrows(), q.ncols());
                for f in batches {
                    add_gram_product(&mut y, gather_cols(f.as_ref(), support).as_ref(), q);
                }
                y
            }
            (None, Fitted::Gram(_)) => unreachable!("the Gram route always has an operator"),
        };
        if let Some(held) = held {
            let pos = positions(support, self.lit.len());
            for k in held {
                let ht = k.held_out_t(&pos, support.len());
                add_gram_product(&mut y, ht.transpose(), q);
            }
        }
        y
    }
}

/// `pos[j]`: the index of light `j` in `support`, `usize::MAX` off it.
pub(crate) fn positions(support: &[usize], l: usize) -> Vec<usize> {
    let mut pos = vec![usize::MAX; l];
    for (i, &j) in support.iter().enumerate() {
        pos[j] = i;
    }
    pos
}

/// Writes into `out` the symmetric matrix whose lower triangle is that of `g` (square, the
/// size of `out`, contiguous columns), each entry through `f`, column by column in parallel.
/// Column `j` reads row `j` of `g` above the diagonal. Every entry of `out` is written.
pub(crate) fn fill_symmetric<T>(
    g: MatRef<'_, f64>,
    out: faer::MatMut<'_, T>,
    f: impl Fn(f64) -> T + Sync,
) where
    T: faer::traits::ComplexField + Send,
{
    debug_assert!(g.nrows() == g.ncols() && out.nrows() == g.nrows() && out.ncols() == g.ncols());
    out.par_col_iter_mut().enumerate().for_each(|(j, col)| {
        let to = col_slice_mut(col);
        for (i, t) in to[..j].iter_mut().enumerate() {
            *t = f(g[(j, i)]);
        }
        let from = col_slice(g.col(j));
        for (t, &x) in to[j..].iter_mut().zip(&from[j..]) {
            *t = f(x);
        }
    });
}

/// `g[at[i], at[j]] += unscale · (FᵀF)[i, j]` on the lower triangle, for f32 rows `f` (at most
/// one batch of [`crate::basis::BATCH`] rows) and ascending positions `at` (one per column of
/// `f`): the products run in f32 (twice the f64 rate) and are added in f64, each column of `g`
/// by its own task. Transport entries are non-negative, so every term of an entry has the
/// entry's sign and the f32 sum is accurate to about `√2048 · 2⁻²⁴ ≈ 2.7·10⁻⁶` of the entry
/// itself (of the largest entry for signed rows). `f` must be scaled so that its products
/// neither overflow nor leave the normal range (see `BasisCache::add_rows`).
pub(crate) fn add_gram_f32(
    g: faer::MatMut<'_, f64>,
    f: MatRef<'_, f32>,
    unscale: f64,
    at: &[usize],
) {
    let w = f.ncols();
    debug_assert_eq!(at.len(), w);
    // Only the lower triangle is written and read.
    let mut part = Mat::<f32>::zeros(w, w);
    triangular::matmul(
        part.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        f.transpose(),
        BlockStructure::Rectangular,
        f,
        BlockStructure::Rectangular,
        1.0,
        par(),
    );
    add_lower_at(g, part.as_ref(), at, |x| x as f64 * unscale);
}

/// The lower triangle of the square `g` grown to `new × new`, old entry `(i, j)` moved to
/// `(at[i], at[j])` (`at` ascending, one per old row) and every other entry zero.
fn grown_lower(g: MatRef<'_, f64>, at: &[usize], new: usize) -> Mat<f64> {
    let old = g.nrows();
    debug_assert_eq!(at.len(), old);
    debug_assert!(at.windows(2).all(|p| p[0] < p[1]) && at.last().is_none_or(|&a| a < new));
    let mut out = Mat::<f64>::zeros(new, new);
    for jo in 0..old {
        let to = col_slice_mut(out.as_mut().col_mut(at[jo]));
        for (io, &v) in col_slice(g.col(jo)).iter().enumerate().skip(jo) {
            to[at[io]] = v;
        }
    }
    out
}

/// `g[at[i], at[j]] += to_f64(part[i, j])` on the lower triangle (`i ≥ j`), for ascending
/// positions `at` (one per column of the square `part`), each column of `g` by its own task;
/// the rest of `g` is left alone.
fn add_lower_at<T: Copy + Sync>(
    g: faer::MatMut<'_, f64>,
    part: MatRef<'_, T>,
    at: &[usize],
    to_f64: impl Fn(T) -> f64 + Sync,
) {
    let w = part.ncols();
    debug_assert_eq!(at.len(), w);
    debug_assert!(at.windows(2).all(|p| p[0] < p[1]));
    let mut src = vec![usize::MAX; g.ncols()];
    for (k, &c) in at.iter().enumerate() {
        src[c] = k;
    }
    // Whether `at` is a run of consecutive positions (the batch reaches every lit light).
    let run = at.last().is_none_or(|&last| last + 1 - at[0] == w);
    g.par_col_iter_mut().enumerate().for_each(|(c, col)| {
        let j = src[c];
        if j == usize::MAX {
            return;
        }
        let from = &col_slice(part.col(j))[j..];
        let to = col_slice_mut(col);
        if run {
            for (d, &x) in to[c..].iter_mut().zip(from) {
                *d += to_f64(x);
            }
        } else {
            for (&i, &x) in at[j..].iter().zip(from) {
                to[i] += to_f64(x);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// The f32 Gram products against the f64 Gram of the same f32 rows: non-negative rows
    /// (transport) to ~1e-6 of each entry, signed ones to ~1e-6 of the largest entry; the
    /// upper triangle and the positions no column maps to are left alone, whether the columns
    /// land on consecutive positions or spread out.
    #[test]
    fn f32_gram_products_match_the_f64_gram() {
        let mut rng = Pcg64::seed_from_u64(7);
        for (signed, spread) in [(false, false), (true, false), (false, true)] {
            let (rows, w) = (crate::basis::BATCH - 37, 61);
            let f: Vec<f32> = (0..rows * w)
                .map(|_| {
                    // Entries spanning 10⁶, a third of them zero (shadowed lights).
                    let x: f64 = rng.random_range(0.0..1.0);
                    let v = if x < 0.33 { 0.0 } else { 10f64.powf(-6.0 * x) };
                    let v = if signed && rng.random_bool(0.5) {
                        -v
                    } else {
                        v
                    };
                    v as f32
                })
                .collect();
            let f32m = MatRef::from_row_major_slice(&f, rows, w);
            let f64m = Mat::from_fn(rows, w, |i, j| f[i * w + j] as f64);
            let exact = matmul(f64m.transpose(), f64m.as_ref());
            // Spread: column k of the rows at position 3k + 1 of a larger Gram.
            let (size, at): (usize, Vec<usize>) = if spread {
                (3 * w + 2, (0..w).map(|k| 3 * k + 1).collect())
            } else {
                (w, (0..w).collect())
            };
            let mut g = Mat::<f64>::from_fn(size, size, |i, j| if i < j { 7.0 } else { 0.0 });
            add_gram_f32(g.as_mut(), f32m, 1.0, &at);
            for c in 0..size {
                for i in 0..size {
                    if i < c {
                        assert_eq!(g[(i, c)], 7.0, "upper triangle touched");
                    } else if !at.contains(&i) || !at.contains(&c) {
                        assert_eq!(g[(i, c)], 0.0, "({i}, {c}) is no column's position");
                    }
                }
            }
            let largest = (0..w).map(|i| exact[(i, i)]).fold(0.0, f64::max);
            for j in 0..w {
                for i in j..w {
                    let got = g[(at[i], at[j])];
                    let err = (got - exact[(i, j)]).abs();
                    let scale = if signed { largest } else { exact[(i, j)] };
                    assert!(
                        err <= 2e-6 * scale + 1e-300,
                        "({i}, {j}): {got} against {} (signed {signed}, spread {spread})",
                        exact[(i, j)]
                    );
                }
            }
        }
    }

    /// The Gram's growth to newly lit lights moves every old entry of the lower triangle to
    /// its new position and leaves the new lights' rows and columns zero: new lights before,
    /// between and after the old ones, and from an empty Gram.
    #[test]
    fn the_gram_grows_to_new_lights() {
        let lower = |g: &Mat<f64>| -> Vec<f64> {
            (0..g.ncols())
                .flat_map(|j| (j..g.nrows()).map(move |i| (i, j)))
                .map(|(i, j)| g[(i, j)])
                .collect()
        };
        let mut rng = Pcg64::seed_from_u64(5);
        let mut g = Mat::<f64>::zeros(0, 0);
        let mut want = Mat::<f64>::zeros(0, 0);
        // Old positions in the new support, for growths 0 → 40 → 42 (new lights first and in
        // the middle) → 45 → 47 (new lights last) → 94 (every other light new).
        let steps: [(usize, Vec<usize>); 5] = [
            (40, Vec::new()),
            (42, (0..40).map(|i| i + 1 + usize::from(i >= 20)).collect()),
            (45, (0..42).map(|i| i + usize::from(i >= 10) * 3).collect()),
            (47, (0..45).collect()),
            (94, (0..47).map(|i| 2 * i).collect()),
        ];
        for (new, at) in steps {
            g = grown_lower(g.as_ref(), &at, new);
            let mut w = Mat::<f64>::zeros(new, new);
            for (jo, &jn) in at.iter().enumerate() {
                for (io, &i) in at.iter().enumerate().skip(jo) {
                    w[(i, jn)] = want[(io, jo)];
                }
            }
            assert_eq!(lower(&g), lower(&w), "growing to {new}");
            // New entries for the next step, on the whole lower triangle.
            for j in 0..new {
                for i in j..new {
                    let v: f64 = rng.random_range(-1.0..1.0);
                    g[(i, j)] += v;
                    w[(i, j)] += v;
                }
            }
            want = w;
        }
    }
}
