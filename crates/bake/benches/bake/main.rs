//! Bake throughput (`cargo bench -p bake`).
//!
//! Questions, one group each: rays/s of `Baker::rows` against a bare obvhs occlusion loop
//! over the same rays (the bake should lose ≤ 20 % to everything that is not the ray query),
//! 1 thread against 2, and the largest shared scene. Before the criterion groups, a
//! 1-vs-2-thread run prints wall and CPU time, and the full 256², R = 32 default-scene bake
//! runs once and prints the headline figure (set `BAKE_BENCH_QUICK=1` to skip it;
//! `BAKE_BENCH_THREADS_ONLY=1` stops after the thread comparison).
//!
//! Only texels above a visible point's horizon are traced, and pixels that see the sky trace
//! nothing, so the headline bake traces far fewer than `P · l` rays; the bench prints the count.
//! Peak memory of a whole-image bake: `cargo run --release -p bake --example bake_mem -- RES 16`.

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use bake::{BakeSettings, Baker, RayBundle, RaySet, load_scene};
use criterion::{Criterion, Throughput};

#[cfg(feature = "embree-anchor")]
mod embree_anchor;

const TILE: u32 = 32;

fn settings() -> BakeSettings {
    BakeSettings {
        width: 256,
        height: 256,
        cube: 32,
        ..BakeSettings::default()
    }
}

/// Pixels of the `TILE × TILE` tile at tile coordinates `(ty, tx)` of a `width`-wide image.
fn tile(width: u32, ty: u32, tx: u32) -> Vec<u32> {
    (0..TILE * TILE)
        .map(|k| (ty * TILE + k / TILE) * width + tx * TILE + k % TILE)
        .collect()
}

/// Rays of the direct term that `rows` traces for `pixels` (measured by the bare loop).
fn rays_of(baker: &Baker, pixels: &[u32]) -> u64 {
    baker.occlusion_only(pixels).map(|r| r.0).unwrap_or(0)
}

/// The scenes of the anchor: the four, at 256², R = 32.
const ANCHOR_SCENES: [&str; 4] = [
    "TransmissionTest.glb",
    "MetalRoughSpheresNoTextures.glb",
    "Suzanne/Suzanne.gltf",
    "default",
];

/// The anchor's pixels: four 32² tiles (tile coordinates), one in each quadrant of the image.
const ANCHOR_TILES: [(u32, u32); 4] = [(2, 2), (2, 5), (5, 2), (5, 5)];

/// Rounds of the anchor; each traces the ray set once through every tracer, in turn.
const ANCHOR_ROUNDS: usize = 3;

fn scene_named(name: &str) -> anyhow::Result<bake::Scene> {
    if name == "default" {
        return Ok(bake::default_scene());
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name);
    load_scene(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// Writes a ray set: `RLRAYS01`, the direction and bundle counts (u32), the directions
/// (3 × f32), then per bundle its origin count (u32), origins (3 × f32) and one u64 mask per
/// direction; little-endian.
fn write_ray_set(path: &Path, set: &RaySet) -> anyhow::Result<()> {
    let mut b = Vec::new();
    b.extend_from_slice(b"RLRAYS01");
    b.extend_from_slice(&(set.dirs.len() as u32).to_le_bytes());
    b.extend_from_slice(&(set.bundles.len() as u32).to_le_bytes());
    let floats = |b: &mut Vec<u8>, v: &[[f32; 3]]| {
        for x in v.iter().flatten() {
            b.extend_from_slice(&x.to_le_bytes());
        }
    };
    floats(&mut b, &set.dirs);
    for bundle in &set.bundles {
        b.extend_from_slice(&(bundle.origins.len() as u32).to_le_bytes());
        floats(&mut b, &bundle.origins);
        for m in &bundle.masks {
            b.extend_from_slice(&m.to_le_bytes());
        }
    }
    std::fs::write(path, b)?;
    Ok(())
}

/// Reads what [`write_ray_set`] wrote.
fn read_ray_set(path: &Path) -> anyhow::Result<RaySet> {
    let bytes = std::fs::read(path)?;
    let mut r = Reader {
        bytes: &bytes,
        at: 0,
    };
    if r.take(8)? != b"RLRAYS01" {
        anyhow::bail!("{}: not a ray set", path.display());
    }
    let dirs_n = r.u32()?;
    let bundles_n = r.u32()?;
    let dirs = r.vec3s(dirs_n)?;
    let mut bundles = Vec::with_capacity(bundles_n);
    for _ in 0..bundles_n {
        let n = r.u32()?;
        let origins = r.vec3s(n)?;
        let masks = (0..dirs_n)
            .map(|_| Ok(u64::from_le_bytes(r.take(8)?.try_into()?)))
            .collect::<anyhow::Result<_>>()?;
        bundles.push(RayBundle { origins, masks });
    }
    Ok(RaySet { dirs, bundles })
}

/// A little-endian cursor over a ray-set file.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> anyhow::Result<&'a [u8]> {
        let s = self
            .bytes
            .get(self.at..self.at + n)
            .ok_or_else(|| anyhow::anyhow!("ray set truncated at byte {}", self.at))?;
        self.at += n;
        Ok(s)
    }

    fn u32(&mut self) -> anyhow::Result<usize> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?) as usize)
    }

    fn vec3s(&mut self, n: usize) -> anyhow::Result<Vec<[f32; 3]>> {
        (0..n)
            .map(|_| {
                let mut v = [0.0; 3];
                for x in &mut v {
                    *x = f32::from_le_bytes(self.take(4)?.try_into()?);
                }
                Ok(v)
            })
            .collect()
    }
}

/// Rays on which two tracers' answers differ.
fn disagreements(a: &[Vec<u64>], b: &[Vec<u64>]) -> u64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x ^ y).count_ones() as u64)
        .sum()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The anchor: the identical ray set (the direct term's visibility rays of [`ANCHOR_TILES`],
/// written to a file once and read back) traced on one thread through the baker's direction
/// bundles, through obvhs's single-ray traversal, and (feature `embree-anchor`) through
/// Embree 3's `rtcOccluded1` and `rtcOccluded8`. Prints rays/s per core, medians of
/// [`ANCHOR_ROUNDS`] interleaved rounds, and how many answers differ from the bundles'.
fn anchor() -> anyhow::Result<()> {
    for name in ANCHOR_SCENES {
        let scene = scene_named(name)?;
        let baker = Baker::new(&scene, &settings())?;
        let pixels: Vec<u32> = ANCHOR_TILES
            .iter()
            .flat_map(|&(ty, tx)| tile(256, ty, tx))
            .collect();
        let slug: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("anchor-rays-{slug}.bin"));
        write_ray_set(&path, &baker.visibility_rays(&pixels)?)?;
        let set = read_ray_set(&path)?;
        let rays = set.rays();
        #[cfg(feature = "embree-anchor")]
        let embree = embree_anchor::Anchor::new(scene.triangles())?;
        type Tracer<'a> = (&'a str, Box<dyn Fn(&RaySet) -> Vec<Vec<u64>> + 'a>);
        let mut tracers: Vec<Tracer> = vec![
            ("relight bundles", Box::new(|s| baker.trace_ray_set(s))),
            (
                "obvhs single-ray",
                Box::new(|s| baker.trace_ray_set_single(s)),
            ),
        ];
        #[cfg(feature = "embree-anchor")]
        {
            tracers.push(("Embree rtcOccluded1", Box::new(|s| embree.trace1(s))));
            tracers.push(("Embree rtcOccluded8", Box::new(|s| embree.trace8(s))));
        }
        let mut secs = vec![Vec::new(); tracers.len()];
        let mut answers = vec![Vec::new(); tracers.len()];
        for _ in 0..ANCHOR_ROUNDS {
            for (k, (_, trace)) in tracers.iter_mut().enumerate() {
                let t0 = Instant::now();
                answers[k] = black_box(trace(&set));
                secs[k].push(t0.elapsed().as_secs_f64());
            }
        }
        let blocked: u64 = answers[0]
            .iter()
            .flatten()
            .map(|m| m.count_ones() as u64)
            .sum();
        println!(
            "anchor: {name}: {} tris, {rays} rays from {} px ({:.1} % blocked), 1 thread, \
             median of {ANCHOR_ROUNDS} (load average {}):",
            scene.triangle_count(),
            pixels.len(),
            100.0 * blocked as f64 / rays.max(1) as f64,
            load_average()
        );
        let base = median(secs[0].clone());
        for (k, (label, _)) in tracers.iter().enumerate() {
            let s = median(secs[k].clone());
            println!(
                "anchor:   {label:<20} {:6.2} Mrays/s  ({:.2}x the bundles' time)  {} answers differ from the bundles'",
                rays as f64 / s * 1e-6,
                s / base,
                disagreements(&answers[0], &answers[k])
            );
        }
    }
    Ok(())
}

fn load_average() -> String {
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    load.split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

fn headline() -> anyhow::Result<()> {
    let scene = bake::default_scene();
    let t0 = Instant::now();
    let baker = Baker::new(&scene, &settings())?;
    let setup = t0.elapsed().as_secs_f64();
    println!("{}", baker.plan());
    let l = baker.cubemap().lights();
    let tiles = 256 / TILE;
    let mut out = vec![0.0f32; (TILE * TILE) as usize * l];
    let before = baker.rays_traced();
    let mut checksum = 0.0f64;
    let mut bake_s = 0.0;
    for ty in 0..tiles {
        for tx in 0..tiles {
            let pixels = tile(256, ty, tx);
            let t1 = Instant::now();
            baker.rows(&pixels, &mut out)?;
            bake_s += t1.elapsed().as_secs_f64();
            checksum += out.iter().map(|&v| v as f64).sum::<f64>();
        }
    }
    let rays = baker.rays_traced() - before;
    let all: Vec<u32> = (0..256 * 256).collect();
    let t2 = Instant::now();
    let (bare_rays, occluded) = baker.occlusion_only(&all)?;
    let bare_s = t2.elapsed().as_secs_f64();
    println!(
        "headline: default scene 256x256, R=32 (l={l}), {} threads: setup {setup:.2} s, \
         full bake {bake_s:.2} s, {rays} rays, {:.2} Mrays/s (Σ T = {checksum:.1})",
        rayon::current_num_threads(),
        rays as f64 / bake_s * 1e-6
    );
    println!(
        "headline: bare obvhs occlusion loop over the same {bare_rays} rays ({occluded} occluded): \
         {bare_s:.2} s, {:.2} Mrays/s; bake/bare time = {:.3} (non-ray-query overhead {:.1} %)",
        bare_rays as f64 / bare_s * 1e-6,
        bake_s / bare_s,
        100.0 * (1.0 - bare_s / bake_s)
    );
    for e in baker.effect_report() {
        println!(
            "headline: effect {:<16} on={} seconds={:.2} rays={}",
            e.name, e.on, e.seconds, e.rays
        );
    }
    Ok(())
}

/// Process CPU seconds (user + system) from `/proc/self/stat`, at clock-tick resolution.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest.split_whitespace().collect())
        .unwrap_or_default();
    let tick = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // Fields 14 and 15 of stat (utime, stime) are at 11 and 12 after the command name.
    (tick(11) + tick(12)) / 100.0
}

/// 1 thread against 2 on the same four tiles: wall-clock speedup, and CPU seconds per ray
/// (equal CPU per ray means the parallel version does no extra work, so on an idle machine
/// the speedup is the thread count).
fn thread_scaling() -> anyhow::Result<()> {
    let baker = Baker::new(&bake::default_scene(), &settings())?;
    let l = baker.cubemap().lights();
    let tiles: Vec<Vec<u32>> = (3..5)
        .flat_map(|ty| (3..5).map(move |tx| tile(256, ty, tx)))
        .collect();
    let mut out = vec![0.0f32; (TILE * TILE) as usize * l];
    let mut wall = Vec::new();
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        let r0 = baker.rays_traced();
        let (t0, c0) = (Instant::now(), cpu_seconds());
        pool.install(|| -> anyhow::Result<()> {
            for t in &tiles {
                baker.rows(t, &mut out)?;
            }
            Ok(())
        })?;
        let (w, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        let rays = baker.rays_traced() - r0;
        println!(
            "threads: {threads} thread(s): {w:.2} s wall, {cpu:.2} s CPU, {:.2} Mrays/s, \
             {:.1} ns CPU per ray",
            rays as f64 / w * 1e-6,
            cpu / rays as f64 * 1e9
        );
        wall.push(w);
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "threads: speedup 2 vs 1 = {:.2}x (load average {})",
        wall[0] / wall[1],
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    Ok(())
}

fn bench_default(c: &mut Criterion) {
    let scene = bake::default_scene();
    let Ok(baker) = Baker::new(&scene, &settings()) else {
        return;
    };
    let l = baker.cubemap().lights();
    // A tile across the plant's shadow and the sphere (rows 128..160, columns 96..128).
    let pixels = tile(256, 4, 3);
    let rays = rays_of(&baker, &pixels);
    let mut out = vec![0.0f32; pixels.len() * l];
    let mut g = c.benchmark_group("default_256_R32_tile32");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rays));
    g.bench_function("bake_rows", |b| {
        b.iter(|| baker.rows(black_box(&pixels), &mut out))
    });
    g.bench_function("bare_obvhs_occlusion", |b| {
        b.iter(|| baker.occlusion_only(black_box(&pixels)))
    });
    // As inside `relight bake`, where faer's AVX-512 kernels run on the same threads between
    // batches of rows and leave the vector registers' upper halves dirty: the rows clear that
    // state first, so this should read as `bake_rows` (`simd_state`).
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        g.bench_function("bake_rows_after_dirty_upper_state", |b| {
            b.iter(|| {
                dirty_upper_state();
                baker.rows(black_box(&pixels), &mut out)
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("threads_default_tile32");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rays));
    for threads in [1usize, 2] {
        let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(threads).build() else {
            continue;
        };
        g.bench_function(format!("{threads}_threads"), |b| {
            b.iter(|| pool.install(|| baker.rows(black_box(&pixels), &mut out)))
        });
    }
    g.finish();
}

/// Leaves the upper half of `ymm0` set on every thread of the global pool, as a 256- or 512-bit
/// kernel that returns without `vzeroupper` does.
#[cfg(target_arch = "x86_64")]
fn dirty_upper_state() {
    rayon::broadcast(|_| {
        // SAFETY: the caller checked for AVX; `ymm0` is declared clobbered.
        unsafe { std::arch::asm!("vpcmpeqd ymm0, ymm0, ymm0", out("ymm0") _) }
    });
}

fn bench_largest(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes/MetalRoughSpheresNoTextures.glb");
    let t0 = Instant::now();
    let scene = load_scene(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let Ok(baker) = Baker::new(&scene, &settings()) else {
        return;
    };
    println!(
        "MetalRoughSpheresNoTextures: {} tris, load {load:.2} s, BVH + G-buffer + plan {:.2} s\n{}",
        scene.triangle_count(),
        t1.elapsed().as_secs_f64(),
        baker.plan()
    );
    let l = baker.cubemap().lights();
    // The centre tile of the image (the sphere grid).
    let pixels = tile(256, 4, 4);
    let rays = rays_of(&baker, &pixels);
    let mut out = vec![0.0f32; pixels.len() * l];
    let mut g = c.benchmark_group("metal_rough_spheres_256_R32_tile32");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rays));
    g.bench_function("bake_rows", |b| {
        b.iter(|| baker.rows(black_box(&pixels), &mut out))
    });
    g.bench_function("bare_obvhs_occlusion", |b| {
        b.iter(|| baker.occlusion_only(black_box(&pixels)))
    });
    g.finish();
}

fn main() -> anyhow::Result<()> {
    if std::env::var_os("BAKE_BENCH_QUICK").is_none() {
        anchor()?;
    }
    if std::env::var_os("BAKE_BENCH_ANCHOR_ONLY").is_some() {
        return Ok(());
    }
    thread_scaling()?;
    if std::env::var_os("BAKE_BENCH_THREADS_ONLY").is_some() {
        return Ok(());
    }
    if std::env::var_os("BAKE_BENCH_QUICK").is_none() {
        headline()?;
    }
    let mut c = Criterion::default().configure_from_args();
    bench_default(&mut c);
    bench_largest(&mut c);
    c.final_summary();
    Ok(())
}
