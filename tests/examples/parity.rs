//! The compression of the default scene (256², R = 32) beside its bake, in alternating rounds:
//! each round a bare bake (every row traced, tile by tile into one reused buffer, as
//! `cargo bench -p bake --bench bake -- headline` times it), then what `relight bake default`
//! does in one process, the compression asking the ray tracer for its rows as it goes. Prints
//! for each round the bare bake, the ray tracing inside the compressing process (the baker's
//! own shadow-ray time), the compression (the total less the time inside the source's `rows`:
//! the sample's, fetched one batch at a time, and half the tile pass's, whose tiles fetch two at
//! a time) and its ratios to both, then the medians. The model's cost and error are printed
//! too: they are `relight bake default`'s.
//!
//! ```text
//! cargo run --release -p relight-tests --example parity -- 5
//! ```

use std::time::Instant;

use anyhow::{Context, bail};

const SIDE: u32 = 256;
const TILE: u32 = 64;

/// Rows straight from the ray tracer, as `relight bake` serves them.
struct Traced<'a>(&'a bake::Baker);

impl compress::TransportSource for Traced<'_> {
    fn width(&self) -> usize {
        self.0.gbuffer().width as usize
    }
    fn height(&self) -> usize {
        self.0.gbuffer().height as usize
    }
    fn lights(&self) -> usize {
        self.0.cubemap().lights()
    }
    fn active(&self, pixel: usize) -> bool {
        self.0.gbuffer().mask[pixel] != 0
    }
    fn rows(&self, pixels: &[u32], out: &mut [f32]) -> Result<(), compress::SourceError> {
        Ok(self.0.rows(pixels, out)?)
    }
}

fn settings() -> bake::BakeSettings {
    bake::BakeSettings {
        width: SIDE,
        height: SIDE,
        cube: 32,
        ..Default::default()
    }
}

/// Seconds inside the baker's `rows` for every row of the image, tile by tile.
fn bare_bake(scene: &bake::Scene) -> anyhow::Result<f64> {
    let baker = bake::Baker::new(scene, &settings())?;
    let l = baker.cubemap().lights();
    let mut out = vec![0.0f32; (TILE * TILE) as usize * l];
    let mut seconds = 0.0;
    for ty in 0..SIDE / TILE {
        for tx in 0..SIDE / TILE {
            let pixels: Vec<u32> = (0..TILE * TILE)
                .map(|i| (ty * TILE + i / TILE) * SIDE + tx * TILE + i % TILE)
                .collect();
            let t = Instant::now();
            baker.rows(&pixels, &mut out)?;
            seconds += t.elapsed().as_secs_f64();
        }
    }
    Ok(seconds)
}

struct Round {
    bare: f64,
    tracing: f64,
    compression: f64,
}

/// The bake and compression of `relight bake default`: (ray tracing, compression) seconds.
fn bake_and_compress(scene: &bake::Scene) -> anyhow::Result<(f64, f64, compress::CompressReport)> {
    let baker = bake::Baker::new(scene, &settings())?;
    let cs = compress::CompressSettings {
        seed: 1,
        ..Default::default()
    };
    let (_, report) = compress::compress(&Traced(&baker), &cs, &|_| {})?;
    let tracing = baker
        .effect_report()
        .iter()
        .find(|e| e.name == "shadows")
        .map(|e| e.seconds)
        .context("the baker reports no shadow rays")?;
    let s = &report.seconds;
    let compression = s.total - s.global_basis_split.rows - s.rows / 2.0;
    Ok((tracing, compression, report))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rounds: usize = match args.as_slice() {
        [] => 3,
        [n] => n.parse().with_context(|| format!("rounds {n:?}"))?,
        _ => bail!("usage: parity [ROUNDS]"),
    };
    if rounds == 0 {
        bail!("at least one round");
    }
    let scene = bake::default_scene();
    println!(
        "{:>5} {:>9} {:>9} {:>12} {:>11} {:>9} | {:>4} {:>8} {:>10}",
        "round",
        "bare s",
        "tracing s",
        "compression",
        "/ tracing",
        "/ bare",
        "N",
        "cost/px",
        "error"
    );
    let mut all = Vec::new();
    for k in 1..=rounds {
        let bare = bare_bake(&scene)?;
        let (tracing, compression, r) = bake_and_compress(&scene)?;
        println!(
            "{k:>5} {bare:>9.2} {tracing:>9.2} {compression:>12.2} {:>11.3} {:>9.3} | {:>4} {:>8.3} {:>10.6}",
            compression / tracing,
            compression / bare,
            r.n_global,
            r.cost_per_pixel,
            r.rel_error,
        );
        all.push(Round {
            bare,
            tracing,
            compression,
        });
    }
    let m = |f: &dyn Fn(&Round) -> f64| median(all.iter().map(f).collect());
    println!(
        "median {:>8.2} {:>9.2} {:>12.2} {:>11.3} {:>9.3}",
        m(&|r| r.bare),
        m(&|r| r.tracing),
        m(&|r| r.compression),
        m(&|r| r.compression / r.tracing),
        m(&|r| r.compression / r.bare),
    );
    Ok(())
}
