//! Blockwise adaptive PCA held to an image tolerance (docs/design.md §5): the default method,
//! `image-adaptive`.
//!
//! There is no global light basis: a global basis that keeps the sun's hard shadows on glossy
//! surfaces needs nearly as many vectors as there are lit lights, so each block's `W_i` is
//! taken over the lit lights themselves (`V_g` is the selection of the lights some pixel sees,
//! [`Model::lit`]). The image is cut into groups of `tile × tile` pixels that share an error
//! budget; each group into [`ROOT`]-pixel quadtrees, whose nodes are factored by the
//! eigenvectors of their Gram matrix with the exact image error of every rank under every
//! probe light (`node`). The blocks and ranks are chosen at the least cost whose error meets
//! the group's share of every probe's budget (`rd`), so the tolerance holds for the whole
//! image under every probe: `(1/P) Σ_x e_k(x)² ≤ ε²` for every probe `k`, with `e_k(x)` the
//! relative error of [`crate::accuracy`] at the floor the sample sets (`floor`).

mod floor;
mod node;
mod rd;

use std::time::Instant;

use faer::Mat;
use rayon::prelude::*;

use crate::accuracy::{ImageAccuracy, ProbeSet};
use crate::model::{Block, ErrorStats, Model};
use crate::{CompressError, CompressReport, CompressSettings, Progress, TransportSource};
use node::{Tile, TileInput};

/// Side of a quadtree's root. Larger roots cost a cubic eigen solve each and are not chosen at
/// image tolerances of a few per cent, where the blocks that pay are 2–8 pixels wide.
pub const ROOT: usize = 16;

/// Compresses `source` so that the relit image under every light of `probes` is within
/// `settings.tolerance` (module doc). Reads `tolerance`, `tile` (the budget group) and
/// `min_block` from `settings`.
pub fn compress_image(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    probes: &ProbeSet,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(Model, CompressReport), CompressError> {
    let t0 = Instant::now();
    validate(source, settings, probes)?;
    let (width, height, l) = (source.width(), source.height(), source.lights());
    let active: Vec<u32> = (0..width * height)
        .filter(|&p| source.active(p))
        .map(|p| p as u32)
        .collect();
    if active.is_empty() {
        return Err(CompressError::NoActivePixels);
    }
    progress(Progress {
        stage: "probe floors",
        done: 0,
        total: 1,
    });
    let sampled = floor::sample(source, &active, probes)?;
    let probe_cols = Mat::<f64>::from_fn(l, probes.len(), |j, q| probes.probe(q)[j] as f64);
    let input = TileInput {
        width,
        lights: l,
        probes: probe_cols.as_ref(),
        floors: &sampled.floors,
        min_block: settings.min_block as u32,
    };
    let groups = group_rects(width, height, settings.tile);
    let eps2 = settings.tolerance * settings.tolerance;
    let mut parts = Vec::with_capacity(groups.len());
    let mut err = vec![0.0f64; probes.len()];
    let t_tiles = Instant::now();
    for (g, rect) in groups.iter().enumerate() {
        progress(Progress {
            stage: "tiles",
            done: g,
            total: groups.len(),
        });
        let part = compress_group(source, *rect, &input, eps2, sampled.lit as f64)?;
        for (e, v) in err.iter_mut().zip(&part.err) {
            *e += v;
        }
        parts.push(part);
    }
    progress(Progress {
        stage: "tiles",
        done: groups.len(),
        total: groups.len(),
    });
    let seconds_tiles = t_tiles.elapsed().as_secs_f64();
    let accuracy = ImageAccuracy::from_sums(&err, active.len(), probes);
    let mut model = assemble(parts, width, height, l, &active);
    model.tolerance = settings.tolerance;
    model.accuracy = Some(accuracy.clone());
    let report = report(&model, settings, accuracy, seconds_tiles, t0);
    Ok((model, report))
}

fn validate(
    source: &dyn TransportSource,
    settings: &CompressSettings,
    probes: &ProbeSet,
) -> Result<(), CompressError> {
    let bad = |m: String| Err(CompressError::Settings(m));
    if !(settings.tolerance > 0.0 && settings.tolerance < 1.0) {
        return bad(format!(
            "tolerance {} is not in (0, 1): the image error is relative, and 0 would keep T whole",
            settings.tolerance
        ));
    }
    if settings.tile == 0 || settings.min_block == 0 {
        return bad("tile and min_block must be positive".into());
    }
    if probes.is_empty() || probes.lights != source.lights() {
        return bad(format!(
            "the probe set has {} probes of {} lights; the transport has {} lights",
            probes.len(),
            probes.lights,
            source.lights()
        ));
    }
    Ok(())
}

/// Rows of `pixels` from the source, checked finite.
pub(crate) fn fetch(
    source: &dyn TransportSource,
    pixels: &[u32],
    out: &mut [f32],
) -> Result<(), CompressError> {
    source
        .rows(pixels, out)
        .map_err(|e| CompressError::Source {
            pixel: pixels.first().copied().unwrap_or(0),
            source: e,
        })?;
    let l = source.lights();
    if let Some(i) = out.iter().position(|v| !v.is_finite()) {
        return Err(CompressError::NonFinite {
            pixel: pixels[i / l],
            light: i % l,
            value: out[i],
        });
    }
    Ok(())
}

/// Budget groups of `side × side` pixels (clipped at the image edge), in scanline order.
fn group_rects(width: usize, height: usize, side: usize) -> Vec<[u32; 4]> {
    let mut out = Vec::new();
    for y in (0..height).step_by(side) {
        for x in (0..width).step_by(side) {
            out.push([
                x as u32,
                y as u32,
                side.min(width - x) as u32,
                side.min(height - y) as u32,
            ]);
        }
    }
    out
}

/// The blocks of one group, `W_i` on its tile's support.
struct Part {
    blocks: Vec<PartBlock>,
    /// Per probe, summed squared relative error.
    err: Vec<f64>,
    /// `‖T‖²` and the truncation loss `‖T − T̃‖²` over the group.
    norm2: f64,
    loss2: f64,
}

struct PartBlock {
    rect: [u32; 4],
    pixels: Vec<u32>,
    /// `p × n`, row-major.
    u: Vec<f32>,
    /// `n × s`, row-major, on `support`.
    w: Vec<f32>,
    support: std::sync::Arc<Vec<u32>>,
    sigma: Vec<f32>,
}

fn compress_group(
    source: &dyn TransportSource,
    rect: [u32; 4],
    input: &TileInput<'_>,
    eps2: f64,
    n_lights: f64,
) -> Result<Part, CompressError> {
    let l = input.lights;
    let tiles_px: Vec<([u32; 4], Vec<u32>)> = group_rects(rect[2] as usize, rect[3] as usize, ROOT)
        .into_iter()
        .map(|[x, y, w, h]| {
            let r = [rect[0] + x, rect[1] + y, w, h];
            let px = (r[1]..r[1] + r[3])
                .flat_map(|yy| {
                    (r[0]..r[0] + r[2]).map(move |xx| yy as usize * input.width + xx as usize)
                })
                .filter(|&p| source.active(p))
                .map(|p| p as u32)
                .collect();
            (r, px)
        })
        .collect();
    let all: Vec<u32> = tiles_px
        .iter()
        .flat_map(|(_, p)| p.iter().copied())
        .collect();
    let k = input.floors.len();
    if all.is_empty() {
        return Ok(Part {
            blocks: Vec::new(),
            err: vec![0.0; k],
            norm2: 0.0,
            loss2: 0.0,
        });
    }
    let mut rows = vec![0.0f32; all.len() * l];
    fetch(source, &all, &mut rows)?;
    let mut offsets = Vec::with_capacity(tiles_px.len());
    let mut at = 0;
    for (_, px) in &tiles_px {
        offsets.push(at);
        at += px.len();
    }
    let tiles: Vec<Tile> = tiles_px
        .into_par_iter()
        .zip(offsets.into_par_iter())
        .filter(|((_, px), _)| !px.is_empty())
        .map(|((r, px), off)| {
            let m = px.len();
            Tile::build(r, px, &rows[off * l..(off + m) * l], input)
        })
        .collect::<Result<_, _>>()?;
    drop(rows);
    let budget = vec![eps2 * all.len() as f64; k];
    let choice = rd::choose(&tiles, &budget, n_lights);
    let norm2: f64 = tiles.iter().map(|t| t.x.squared_norm_l2()).sum();
    let supports: Vec<std::sync::Arc<Vec<u32>>> = tiles
        .iter()
        .map(|t| std::sync::Arc::new(t.support.clone()))
        .collect();
    let blocks: Vec<(PartBlock, f64)> = choice
        .leaves
        .par_iter()
        .map(|leaf| {
            factors(
                &tiles[leaf.tile],
                leaf.node,
                leaf.rank,
                supports[leaf.tile].clone(),
            )
        })
        .collect();
    let loss2 = blocks.iter().map(|(_, l)| l).sum::<f64>().max(0.0);
    Ok(Part {
        blocks: blocks.into_iter().map(|(b, _)| b).collect(),
        err: choice.err,
        norm2,
        loss2,
    })
}

/// `U_n` and `W = U_nᵀ X` of one chosen node, and its Frobenius loss `‖X‖² − ‖W‖²`.
fn factors(
    tile: &Tile,
    node: usize,
    rank: usize,
    support: std::sync::Arc<Vec<u32>>,
) -> (PartBlock, f64) {
    let nd = &tile.nodes[node];
    let p = nd.p();
    let s = tile.support.len();
    let xr = Mat::<f64>::from_fn(p, s, |i, j| tile.x[(nd.rows[i], j)]);
    let un = nd.u.subcols(0, rank);
    let w = node::product(un.transpose(), xr.as_ref());
    let mut u = Vec::with_capacity(p * rank);
    for i in 0..p {
        for j in 0..rank {
            u.push(un[(i, j)] as f32);
        }
    }
    let mut wv = Vec::with_capacity(rank * s);
    let mut sigma = Vec::with_capacity(rank);
    for i in 0..rank {
        let mut sq = 0.0;
        for j in 0..s {
            let v = w[(i, j)];
            sq += v * v;
            wv.push(v as f32);
        }
        sigma.push(sq.sqrt() as f32);
    }
    let loss = xr.squared_norm_l2() - w.squared_norm_l2();
    let pixels = nd.rows.iter().map(|&r| tile.pixels[r]).collect();
    (
        PartBlock {
            rect: nd.rect,
            pixels,
            u,
            w: wv,
            support,
            sigma,
        },
        loss,
    )
}

/// The model from the groups' blocks: `W_i` re-indexed from tile supports to the lit lights.
fn assemble(parts: Vec<Part>, width: usize, height: usize, l: usize, active: &[u32]) -> Model {
    let mut used = vec![false; l];
    for b in parts.iter().flat_map(|p| &p.blocks) {
        if !b.sigma.is_empty() {
            for &j in b.support.iter() {
                used[j as usize] = true;
            }
        }
    }
    let lit: Vec<u32> = (0..l as u32).filter(|&j| used[j as usize]).collect();
    let mut column = vec![u32::MAX; l];
    for (c, &j) in lit.iter().enumerate() {
        column[j as usize] = c as u32;
    }
    let n_lit = lit.len();
    let (norm2, loss2): (f64, f64) = parts
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.norm2, b + p.loss2));
    let mut model = Model {
        width: width as u32,
        height: height as u32,
        cube: ((l / 6) as f64).sqrt().round() as u32,
        n_global: n_lit as u32,
        method: crate::Method::ImageAdaptive.to_string(),
        lit,
        ..Model::default()
    };
    for b in parts.into_iter().flat_map(|p| p.blocks) {
        let n = b.sigma.len();
        let s = b.support.len();
        model.blocks.push(Block {
            x0: b.rect[0],
            y0: b.rect[1],
            w: b.rect[2],
            h: b.rect[3],
            p: b.pixels.len() as u32,
            n: n as u32,
            pixel_offset: model.pixels.len() as u64,
            u_offset: model.u.len() as u64,
            w_offset: model.w.len() as u64,
            sigma_offset: model.sigma.len() as u64,
        });
        model.pixels.extend_from_slice(&b.pixels);
        model.u.extend_from_slice(&b.u);
        model.sigma.extend_from_slice(&b.sigma);
        let start = model.w.len();
        model.w.resize(start + n * n_lit, 0.0);
        for i in 0..n {
            for (c, &j) in b.support.iter().enumerate() {
                model.w[start + i * n_lit + column[j as usize] as usize] = b.w[i * s + c];
            }
        }
    }
    let mut mask = vec![0u8; width * height];
    for &p in active {
        mask[p as usize] = 1;
    }
    model.mask = mask;
    let norm_t = norm2.sqrt();
    model.error = ErrorStats {
        norm_t,
        global_loss: 0.0,
        block_loss: loss2.sqrt(),
        rel_error: if norm_t > 0.0 {
            loss2.sqrt() / norm_t
        } else {
            0.0
        },
    };
    model
}

fn report(
    model: &Model,
    settings: &CompressSettings,
    accuracy: ImageAccuracy,
    seconds_tiles: f64,
    t0: Instant,
) -> CompressReport {
    let n_global = model.n_global as u64;
    let global_term: u64 = model.blocks.iter().map(|b| b.n as u64 * n_global).sum();
    let pixel_term: u64 = model.blocks.iter().map(|b| b.n as u64 * b.p as u64).sum();
    let nb = model.blocks.len().max(1);
    let mut r = CompressReport {
        method: model.method.clone(),
        width: model.width as usize,
        height: model.height as usize,
        lights: model.lights(),
        active_pixels: model.active_pixels(),
        tolerance: settings.tolerance,
        energy: 1.0,
        n_global: model.n_global as usize,
        blocks: model.blocks.len(),
        mean_n: model.blocks.iter().map(|b| b.n as f64).sum::<f64>() / nb as f64,
        max_n: model.blocks.iter().map(|b| b.n as usize).max().unwrap_or(0),
        cost_global_term: global_term,
        cost_pixel_term: pixel_term,
        cost_total: global_term + pixel_term,
        cost_per_pixel: model.cost_per_pixel(),
        global_pca_cost_per_pixel: model.n_global as f64,
        norm_t: model.error.norm_t,
        block_loss: model.error.block_loss,
        rel_error: model.error.rel_error,
        image_error: Some(accuracy),
        ..CompressReport::default()
    };
    r.seconds.tiles = seconds_tiles;
    r.seconds.total = t0.elapsed().as_secs_f64();
    r
}
