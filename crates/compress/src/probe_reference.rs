//! The exact images of a transport under a probe set, computed once so that many models of the
//! same transport (a sweep of methods and tolerances) are measured against them without
//! re-reading `T`, and a model's images under all probes at once as block matrix products.

use faer::Mat;
use rayon::prelude::*;

use crate::accuracy::{FLOOR, ProbeErrors, ProbeSet, image_error};
use crate::dense::matmul;
use crate::fetch::fetch_into;
use crate::{CompressError, Model, TransportSource};

/// Rows read at a time.
const BATCH: usize = 1024;

/// `b_k = T L_k` over the surface pixels of one transport, for every probe `k`.
#[derive(Clone, Debug)]
pub struct ProbeReference {
    /// The surface pixels, in image order.
    pub active: Vec<u32>,
    /// Image width of the transport.
    pub width: usize,
    /// Image height of the transport.
    pub height: usize,
    /// `active.len() × K`: the reference of pixel `active[i]` under probe `k`.
    images: Mat<f64>,
}

/// The probes as an `l × K` matrix.
fn probe_matrix(probes: &ProbeSet) -> Mat<f64> {
    Mat::from_fn(probes.lights, probes.len(), |j, k| {
        probes.probe(k)[j] as f64
    })
}

impl ProbeReference {
    /// Reads every surface row of `t` once and multiplies it by every probe (f64).
    pub fn new(t: &dyn TransportSource, probes: &ProbeSet) -> Result<Self, CompressError> {
        let l = t.lights();
        if l != probes.lights {
            return Err(CompressError::Settings(format!(
                "the probes have {} lights and the transport {l}",
                probes.lights
            )));
        }
        let active: Vec<u32> = (0..t.width() * t.height())
            .filter(|&p| t.active(p))
            .map(|p| p as u32)
            .collect();
        let lk = probe_matrix(probes);
        let mut images = Mat::<f64>::zeros(active.len(), probes.len());
        let mut rows = vec![0.0f32; BATCH * l];
        for (c, chunk) in active.chunks(BATCH).enumerate() {
            let rows = &mut rows[..chunk.len() * l];
            fetch_into(t, chunk, rows)?;
            let r = Mat::<f64>::from_fn(chunk.len(), l, |i, j| rows[i * l + j] as f64);
            images
                .as_mut()
                .subrows_mut(c * BATCH, chunk.len())
                .copy_from(matmul(r.as_ref(), lk.as_ref()));
        }
        Ok(Self {
            active,
            width: t.width(),
            height: t.height(),
            images,
        })
    }

    /// Probe `k`'s reference over [`Self::active`].
    pub fn image(&self, k: usize) -> Vec<f64> {
        self.images.col(k).iter().copied().collect()
    }

    /// The image error of `model` under every probe against this reference.
    pub fn errors(&self, model: &Model, probes: &ProbeSet) -> Result<ProbeErrors, CompressError> {
        if model.width as usize != self.width
            || model.height as usize != self.height
            || model.lights() != probes.lights
            || probes.len() != self.images.ncols()
        {
            return Err(CompressError::Settings(format!(
                "the model ({}×{}, {} lights) does not match the reference ({}×{}, {} lights, {} probes)",
                model.width,
                model.height,
                model.lights(),
                self.width,
                self.height,
                probes.lights,
                self.images.ncols()
            )));
        }
        let approx = model_images(model, probes);
        let per_probe = (0..probes.len())
            .into_par_iter()
            .map(|k| {
                let a: Vec<f64> = self
                    .active
                    .iter()
                    .map(|&p| approx[(p as usize, k)])
                    .collect();
                image_error(&self.image(k), &a, FLOOR)
            })
            .collect();
        Ok(ProbeErrors::new(per_probe))
    }
}

/// The image error of `model` under every probe against the exact transport `t`, over the
/// pixels `t` marks active: the independent check of what a bake reports. To measure several
/// models of one transport, build the [`ProbeReference`] once.
pub fn probe_errors(
    model: &Model,
    t: &dyn TransportSource,
    probes: &ProbeSet,
) -> Result<ProbeErrors, CompressError> {
    ProbeReference::new(t, probes)?.errors(model, probes)
}

/// The model's images under every probe, `pixels × K` (0 where no block covers a pixel): per
/// block `U_i (W_i L_g)` with `L_g` for all probes at once, in f64. The same product as
/// [`crate::accuracy::model_image`], one probe per column.
pub fn model_images(model: &Model, probes: &ProbeSet) -> Mat<f64> {
    let n = model.n_global as usize;
    let lk = probe_matrix(probes);
    let lg: Mat<f64> = if model.lit.is_empty() {
        let v = Mat::<f64>::from_fn(probes.lights, n, |j, k| model.basis[j * n + k] as f64);
        matmul(v.transpose(), lk.as_ref())
    } else {
        Mat::from_fn(model.lit.len(), probes.len(), |i, k| {
            lk[(model.lit[i] as usize, k)]
        })
    };
    let parts: Vec<Mat<f64>> = model
        .blocks
        .par_iter()
        .map(|b| {
            let (p, nb) = (b.p as usize, b.n as usize);
            let w = &model.w[b.w_offset as usize..][..nb * n];
            let w = Mat::<f64>::from_fn(nb, n, |i, k| w[i * n + k] as f64);
            let u = &model.u[b.u_offset as usize..][..p * nb];
            let u = Mat::<f64>::from_fn(p, nb, |r, i| u[r * nb + i] as f64);
            matmul(u.as_ref(), matmul(w.as_ref(), lg.as_ref()).as_ref())
        })
        .collect();
    let mut images = Mat::<f64>::zeros(model.width as usize * model.height as usize, probes.len());
    for (b, out) in model.blocks.iter().zip(parts) {
        for r in 0..b.p as usize {
            let px = model.pixels[b.pixel_offset as usize + r] as usize;
            for k in 0..probes.len() {
                images[(px, k)] = out[(r, k)];
            }
        }
    }
    images
}
