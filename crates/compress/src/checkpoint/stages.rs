//! What a checkpoint saves of each stage of a compression: the global basis (or why the
//! attempt stopped), the μ estimate and every tile of a pass.

use std::path::PathBuf;

use crate::basis::GlobalBasis;
use crate::budget::Sums;
use crate::checkpoint::codec::{Enc, ensure};
use crate::checkpoint::store::Store;
use crate::global_loss::BasisGram;
use crate::leaf::Leaf;
use crate::metric::SplitStats;
use crate::report::MuEstimate;
use crate::stability::Stop;
use crate::tile::{ProjectedRows, ProjectedTile, Rect};

const KIND_BASIS: u32 = 1;
const KIND_MU: u32 = 2;
const KIND_LEAVES: u32 = 3;
const KIND_PROJECTED: u32 = 4;
const KIND_STOP: u32 = 5;

/// The saved results of one attempt (one sample size).
pub(crate) struct Attempt<'a> {
    pub(super) store: &'a Store,
    pub(super) dir: PathBuf,
    pub(super) sample_rows: usize,
}

impl<'a> Attempt<'a> {
    /// The saved basis, or `None` (fit it again) where there is none or it is damaged.
    pub(crate) fn load_basis(&self, lights: usize) -> Option<GlobalBasis> {
        let path = self.dir.join("basis.bin");
        let b = self.store.load(&path, KIND_BASIS, |d| {
            let v = d.mat32()?;
            let gram = BasisGram::new(d.mat()?);
            let sample = d.u32s()?;
            let norm2_est = d.f64()?;
            let loss2_est = d.f64()?;
            let n_by_sample = d.history()?;
            let held_out = d.u32()? != 0;
            let n = v.ncols();
            ensure(v.nrows() == lights && n > 0, "basis shape")?;
            ensure(gram.g.nrows() == n && gram.g.ncols() == n, "Gram shape")?;
            ensure(!loss2_est.is_nan(), "no loss estimate")?;
            let (support, v_support) = GlobalBasis::support_of(v.as_ref());
            Ok(GlobalBasis {
                v,
                gram,
                sample,
                norm2_est,
                loss2_est,
                n_by_sample,
                held_out,
                support,
                v_support,
            })
        })?;
        self.reused();
        Some(b)
    }

    /// Saves the basis of an attempt that goes on to the pass over the tiles. `V` is stored
    /// in f32, losslessly: its entries are the f32 values the model stores.
    pub(crate) fn save_basis(&self, b: &GlobalBasis) {
        let GlobalBasis {
            v,
            gram,
            sample,
            norm2_est,
            loss2_est,
            n_by_sample,
            held_out,
            support: _,
            v_support: _,
        } = b;
        let mut e = Enc::default();
        e.mat32(v);
        e.mat(gram.g.as_ref());
        e.u32s(sample);
        e.f64(*norm2_est);
        e.f64(*loss2_est);
        e.history(n_by_sample);
        e.u32(u32::from(*held_out));
        self.store.save(&self.dir.join("basis.bin"), KIND_BASIS, e);
    }

    /// The saved verdict of an attempt that stopped before the pass, or `None`.
    pub(crate) fn load_stop(&self) -> Option<Stop> {
        let path = self.dir.join("stop.bin");
        let stop = self.store.load(&path, KIND_STOP, |d| match d.u32()? {
            0 => Ok(Stop::Grow),
            1 => {
                let loss2 = d.f64()?;
                let norm2 = d.f64()?;
                ensure(loss2.is_finite() && norm2.is_finite(), "non-finite loss")?;
                Ok(Stop::NoBudget { loss2, norm2 })
            }
            k => Err(format!("unknown verdict {k}")),
        })?;
        self.reused();
        Some(stop)
    }

    /// Saves why this attempt stopped before the pass (its basis is not needed again).
    pub(crate) fn save_stop(&self, stop: Stop) {
        let mut e = Enc::default();
        match stop {
            Stop::Grow => e.u32(0),
            Stop::NoBudget { loss2, norm2 } => {
                e.u32(1);
                e.f64(loss2);
                e.f64(norm2);
            }
        }
        self.store.save(&self.dir.join("stop.bin"), KIND_STOP, e);
    }

    /// Counts a loaded attempt, whose sample the run's basis cache has then not seen.
    fn reused(&self) {
        self.store.lock().basis_reused += 1;
        self.store.push_replay(self.sample_rows);
    }

    pub(crate) fn load_mu(&self) -> Option<MuEstimate> {
        let path = self.dir.join("mu.bin");
        let m = self.store.load(&path, KIND_MU, |d| {
            let centres = d.u32s()?;
            let k = d.len(8)?;
            let points = (0..k)
                .map(|_| {
                    let m = d.len(16)?;
                    (0..m)
                        .map(|_| Ok((d.usize()?, d.usize()?)))
                        .collect::<Result<Vec<_>, String>>()
                })
                .collect::<Result<Vec<_>, String>>()?;
            let slope = d.opt_f64()?;
            let mu = d.opt_f64()?;
            let mu_binary = d.opt_f64()?;
            let p_star = d.opt_f64()?;
            let p_star_binary = d.opt_f64()?;
            let has = d.u32()? != 0;
            let c = d.usize()?;
            let p_opt = d.opt_f64()?;
            Ok(MuEstimate {
                centres,
                points,
                slope,
                mu,
                mu_binary,
                p_star,
                p_star_binary,
                predicted_clusters: has.then_some(c),
                p_opt,
            })
        })?;
        self.store.lock().mu_reused += 1;
        Some(m)
    }

    pub(crate) fn save_mu(&self, m: &MuEstimate) {
        let MuEstimate {
            centres,
            points,
            slope,
            mu,
            mu_binary,
            p_star,
            p_star_binary,
            predicted_clusters,
            p_opt,
        } = m;
        let mut e = Enc::default();
        e.u32s(centres);
        e.usize(points.len());
        for row in points {
            e.usize(row.len());
            for &(p, n) in row {
                e.usize(p);
                e.usize(n);
            }
        }
        for v in [slope, mu, mu_binary, p_star, p_star_binary] {
            e.opt_f64(*v);
        }
        e.u32(u32::from(predicted_clusters.is_some()));
        e.usize(predicted_clusters.unwrap_or(0));
        e.opt_f64(*p_opt);
        self.store.save(&self.dir.join("mu.bin"), KIND_MU, e);
    }

    /// Tiles of a streamed pass at per-pixel budgets `tau` / `tau_keep`.
    pub(crate) fn leaves(&self, tau: f64, tau_keep: f64) -> Tiles<'a> {
        Tiles {
            store: self.store,
            dir: self.dir.join(format!(
                "leaves-{:016x}-{:016x}",
                tau.to_bits(),
                tau_keep.to_bits()
            )),
        }
    }

    /// Projected tiles (clustering methods).
    pub(crate) fn projected(&self) -> Tiles<'a> {
        Tiles {
            store: self.store,
            dir: self.dir.join("projected"),
        }
    }
}

/// One tile of a streamed pass: its leaves, exact sums and quadtree statistics.
pub(crate) type TileResult = (Vec<Leaf>, Sums, SplitStats);

/// The per-tile files of one pass.
#[derive(Clone)]
pub(crate) struct Tiles<'a> {
    store: &'a Store,
    dir: PathBuf,
}

impl Tiles<'_> {
    fn path(&self, index: usize) -> PathBuf {
        self.dir.join(format!("t{index:06}.bin"))
    }

    fn reused(&self) {
        self.store.lock().tiles_reused += 1;
    }

    /// Tile `index` (covering `rect`) of a pass with `n_global` basis vectors and `width`
    /// image columns.
    pub(crate) fn load_leaves(
        &self,
        index: usize,
        rect: Rect,
        width: u32,
        n_global: usize,
    ) -> Option<TileResult> {
        let t = self.store.load(&self.path(index), KIND_LEAVES, |d| {
            ensure(d.rect()? == rect, "tile rectangle")?;
            let sums = Sums {
                norm2: d.f64()?,
                loss2: d.f64()?,
            };
            let stats = SplitStats {
                splits_tried: d.usize()?,
                splits_taken: d.usize()?,
                mu_sum: d.f64()?,
                mu_count: d.usize()?,
            };
            let count = d.len(16)?;
            let mut leaves = Vec::with_capacity(count);
            for _ in 0..count {
                let leaf = Leaf {
                    rect: d.rect()?,
                    pixels: d.u32s()?,
                    u: d.f32s()?,
                    w: d.f32s()?,
                    sigma: d.f64s()?,
                    tails: d.f64s()?,
                };
                check_leaf(&leaf, rect, width, n_global)?;
                leaves.push(leaf);
            }
            Ok((leaves, sums, stats))
        })?;
        self.reused();
        Some(t)
    }

    pub(crate) fn save_leaves(&self, index: usize, rect: Rect, t: &TileResult) {
        let (leaves, sums, stats) = t;
        let mut e = Enc::default();
        e.rect(rect);
        e.f64(sums.norm2);
        e.f64(sums.loss2);
        e.usize(stats.splits_tried);
        e.usize(stats.splits_taken);
        e.f64(stats.mu_sum);
        e.usize(stats.mu_count);
        e.usize(leaves.len());
        for l in leaves {
            e.rect(l.rect);
            e.u32s(&l.pixels);
            e.f32s(&l.u);
            e.f32s(&l.w);
            e.f64s(&l.sigma);
            e.f64s(&l.tails);
        }
        self.store.save(&self.path(index), KIND_LEAVES, e);
    }

    pub(crate) fn load_projected(
        &self,
        index: usize,
        rect: Rect,
        width: u32,
        n_global: usize,
    ) -> Option<ProjectedTile> {
        let t = self.store.load(&self.path(index), KIND_PROJECTED, |d| {
            ensure(d.rect()? == rect, "tile rectangle")?;
            let pixels = d.u32s()?;
            let x = d.mat()?;
            let norm2 = d.f64()?;
            let loss2 = d.f64()?;
            let quad = d.f64s()?;
            ensure(
                pixels.iter().all(|&p| rect.contains(p % width, p / width)),
                "pixel outside the tile",
            )?;
            ensure(
                x.nrows() == pixels.len() && x.ncols() == n_global && quad.len() == x.nrows(),
                "projection shape",
            )?;
            Ok(ProjectedTile {
                rect,
                pixels,
                x: ProjectedRows::ColumnMajor(x),
                norm2,
                loss2,
                quad,
                rows: None,
            })
        })?;
        self.reused();
        Some(t)
    }

    pub(crate) fn save_projected(&self, index: usize, t: &ProjectedTile) {
        let mut e = Enc::default();
        e.rect(t.rect);
        e.u32s(&t.pixels);
        e.mat(t.x.view());
        e.f64(t.norm2);
        e.f64(t.loss2);
        e.f64s(&t.quad);
        self.store.save(&self.path(index), KIND_PROJECTED, e);
    }
}

/// The shape invariants `assemble` relies on.
fn check_leaf(l: &Leaf, tile: Rect, width: u32, n_global: usize) -> Result<(), String> {
    let k = l.sigma.len();
    let inside = l.rect.x0 >= tile.x0
        && l.rect.y0 >= tile.y0
        && l.rect.x0 + l.rect.w <= tile.x0 + tile.w
        && l.rect.y0 + l.rect.h <= tile.y0 + tile.h;
    ensure(inside, "leaf outside its tile")?;
    ensure(
        l.pixels
            .iter()
            .all(|&p| l.rect.contains(p % width, p / width)),
        "pixel outside its leaf",
    )?;
    ensure(l.tails.len() == k + 1, "tails length")?;
    ensure(l.u.len() == l.pixels.len() * k, "U shape")?;
    ensure(l.w.len() == k * n_global, "W shape")?;
    Ok(())
}
