//! Compression timing without tracing: dumps the default scene's dense transport matrix
//! (256², R = 32, 1.6 GB) once, then compresses it from the dump with the default settings as
//! often as asked, printing the report's stage times, N, the cost and the error. The bake's
//! ray tracing is the noisiest part of an end-to-end run on a shared machine; this times the
//! compression alone on the very rows `relight bake default` compresses.
//!
//! ```text
//! cargo run --release -p relight-tests --example dense_compress -- dump T.bin
//! cargo run --release -p relight-tests --example dense_compress -- run T.bin 3
//! ```

use std::io::{Read, Write};

use anyhow::{Context, bail};

const SIDE: u32 = 256;
const CUBE: usize = 32;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [mode, path] if mode == "dump" => dump(path),
        [mode, path, rest @ ..] if mode == "run" => {
            let reps = match rest {
                [] => 1,
                [n] => n.parse().with_context(|| format!("repetitions {n:?}"))?,
                _ => bail!("usage: dense_compress run FILE [REPETITIONS]"),
            };
            run(path, reps)
        }
        _ => bail!("usage: dense_compress dump FILE | run FILE [REPETITIONS]"),
    }
}

/// Layout: lights (u64 LE), one mask byte per pixel, then `P × l` f32 LE.
fn dump(path: &str) -> anyhow::Result<()> {
    let settings = bake::BakeSettings {
        width: SIDE,
        height: SIDE,
        cube: CUBE,
        ..Default::default()
    };
    let (_baker, d) = relight_tests::bake_dense(&bake::default_scene(), &settings)?;
    let tmp = format!("{path}.part");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    f.write_all(&(d.lights as u64).to_le_bytes())?;
    let mask: Vec<u8> = d.mask.iter().map(|&m| u8::from(m)).collect();
    f.write_all(&mask)?;
    for chunk in d.t.chunks(1 << 20) {
        let bytes: Vec<u8> = chunk.iter().flat_map(|x| x.to_le_bytes()).collect();
        f.write_all(&bytes)?;
    }
    f.into_inner()?.sync_all()?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

fn run(path: &str, reps: usize) -> anyhow::Result<()> {
    let pixels = (SIDE * SIDE) as usize;
    let mut f = std::fs::File::open(path).with_context(|| format!("opening {path}"))?;
    let mut b8 = [0u8; 8];
    f.read_exact(&mut b8)?;
    let lights = u64::from_le_bytes(b8) as usize;
    if lights != 6 * CUBE * CUBE {
        bail!("{path}: {lights} lights, not a dump of this example");
    }
    let mut mask = vec![0u8; pixels];
    f.read_exact(&mut mask)?;
    let mut raw = vec![0u8; pixels * lights * 4];
    f.read_exact(&mut raw)
        .with_context(|| format!("{path} is truncated"))?;
    let t: Vec<f32> = raw
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    drop(raw);
    let d = compress::DenseSource {
        width: SIDE as usize,
        height: SIDE as usize,
        lights,
        t,
        mask: mask.iter().map(|&m| m != 0).collect(),
    };
    for _ in 0..reps {
        // `relight bake`'s defaults (its `--seed` is 1).
        let cs = compress::CompressSettings {
            seed: 1,
            ..Default::default()
        };
        let (m, r) = compress::compress(&d, &cs, &|_| {})?;
        let s = &r.seconds;
        let g = &s.global_basis_split;
        println!(
            "total {:.2} s: gram {:.2} eigen {:.2} choose {:.2} mu {:.2} tiles {:.2} \
             (projection {:.2}, blocks {:.2} thread-s) | N {} by sample {:?}, {:.3} c/p, error {:.6}",
            s.total,
            g.gram,
            g.eigen,
            g.choose,
            s.mu_estimate,
            s.tiles,
            s.projection,
            s.blocks,
            r.n_global,
            r.n_by_sample,
            m.cost_per_pixel(),
            r.rel_error
        );
        if let Ok(path) = std::env::var("DENSE_COMPRESS_JSON") {
            std::fs::write(&path, serde_json::to_string_pretty(&r)?)?;
        }
    }
    Ok(())
}
