//! Bakes the default scene tile by tile and prints the peak resident memory, to check that
//! memory does not grow with image size beyond the G-buffer.
//!
//! `cargo run --release -p bake --example bake_mem -- 512 16`

use std::time::Instant;

use bake::{BakeSettings, Baker};

fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let res: u32 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(256);
    let cube: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(16);
    let settings = BakeSettings {
        width: res,
        height: res,
        cube,
        ..BakeSettings::default()
    };
    let t = Instant::now();
    let baker = Baker::new(&bake::default_scene(), &settings)?;
    let after_setup = peak_rss_kib();
    let l = baker.cubemap().lights();
    let tile = 32u32;
    let mut out = vec![0.0f32; (tile * tile) as usize * l];
    let mut sum = 0.0f64;
    for ty in 0..res.div_ceil(tile) {
        for tx in 0..res.div_ceil(tile) {
            let pixels: Vec<u32> = (0..tile * tile)
                .map(|k| (ty * tile + k / tile, tx * tile + k % tile))
                .filter(|&(i, j)| i < res && j < res)
                .map(|(i, j)| i * res + j)
                .collect();
            let n = pixels.len() * l;
            baker.rows(&pixels, &mut out[..n])?;
            sum += out[..n].iter().map(|&v| v as f64).sum::<f64>();
        }
    }
    println!(
        "{res}x{res} R={cube}: {:.1} s, {} rays, Σ T = {sum:.1}, peak RSS after setup {} KiB, \
         at end {} KiB (G-buffer {} KiB, tile buffer {} KiB)",
        t.elapsed().as_secs_f64(),
        baker.rays_traced(),
        after_setup.unwrap_or(0),
        peak_rss_kib().unwrap_or(0),
        (res as u64 * res as u64 * 25) / 1024,
        out.len() * 4 / 1024
    );
    Ok(())
}
