//! Frame time of the relighter against the cost model (paper eq. 19, `c = Σ n_i (N + p_i)`),
//! with the baselines evaluated by the same shaders: dense `T·L` (V_g = I, one block with
//! n = l), global PCA (one block, n = N), fixed blocks, and an adaptive-like block mix; plus a
//! plain buffer copy as the bandwidth roofline. GPU time comes from timestamp queries where the
//! adapter has them, otherwise submit → done.
//!
//! `cargo bench -p render` (add `RELIGHT_BENCH_1024=1` for 1024² runs, `RELIGHT_BENCH_SIZES=512`
//! to pick sizes; `RELIGHT_BENCH_HW=1` prefers a hardware adapter; `-- nothing` skips
//! criterion's sampling and keeps the summary). On a CPU adapter every stage is also timed by
//! the process's CPU time, which measures the work whatever else runs on a shared machine.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Duration;

use common::{Rng, orthonormal};
use compress::{Block, Model};
use criterion::Criterion;
use render::env::sky_environment;
use render::gpu::AdapterPreference;
use render::{FrameParams, Gpu, Relighter, SkyParams};

const CUBE: u32 = 16;
const N_GLOBAL: u32 = 128;

/// Which synthetic model.
#[derive(Clone, Copy, Debug)]
enum Kind {
    /// 16×16 super-tiles, each one 16² block (n 18–30) or four 8² blocks (n 5–15).
    Adaptive,
    /// Fixed square blocks of `size` with `n` bases each.
    Fixed { size: u32, n: u32 },
    /// One block of every pixel, n = N.
    Global,
    /// Dense T·L: V_g = I (N = l), one block with n = l and W = I.
    Dense,
}

impl Kind {
    fn name(&self) -> String {
        match self {
            Kind::Adaptive => "adaptive".into(),
            Kind::Fixed { size, n } => format!("fixed{size}_n{n}"),
            Kind::Global => "global_pca".into(),
            Kind::Dense => "dense_TL".into(),
        }
    }
}

fn rect_pixels(res: u32, x0: u32, y0: u32, w: u32, h: u32) -> Vec<u32> {
    (y0..y0 + h)
        .flat_map(|y| (x0..x0 + w).map(move |x| y * res + x))
        .collect()
}

fn push_block(
    m: &mut Model,
    rng: &mut Rng,
    pixels: Vec<u32>,
    n: u32,
    rect: [u32; 4],
    w_identity: bool,
) {
    let n_global = m.n_global as usize;
    let b = Block {
        x0: rect[0],
        y0: rect[1],
        w: rect[2],
        h: rect[3],
        p: pixels.len() as u32,
        n,
        pixel_offset: m.pixels.len() as u64,
        u_offset: m.u.len() as u64,
        w_offset: m.w.len() as u64,
        sigma_offset: m.sigma.len() as u64,
    };
    let count = pixels.len() * n as usize;
    m.u.extend((0..count).map(|_| rng.sym() as f32 * 0.1));
    if w_identity {
        for k in 0..n as usize {
            m.w.extend((0..n_global).map(|j| f32::from(u8::from(j == k))));
        }
    } else {
        m.w.extend((0..n as usize * n_global).map(|_| rng.sym() as f32));
    }
    let mut s = 1.0f32;
    for _ in 0..n {
        m.sigma.push(s);
        s *= 0.9;
    }
    m.pixels.extend(pixels);
    m.blocks.push(b);
}

fn synthetic(kind: Kind, res: u32, seed: u64) -> Model {
    let mut rng = Rng::new(seed);
    let lights = 6 * (CUBE * CUBE) as usize;
    let p = (res * res) as usize;
    let n_global = match kind {
        Kind::Dense => lights as u32,
        _ => N_GLOBAL,
    };
    let basis = match kind {
        Kind::Dense => {
            let mut b = vec![0.0f32; lights * lights];
            for j in 0..lights {
                b[j * lights + j] = 1.0;
            }
            b
        }
        _ => orthonormal(&mut rng, lights, n_global as usize),
    };
    let mut m = Model {
        width: res,
        height: res,
        cube: CUBE,
        n_global,
        method: kind.name(),
        basis,
        albedo: vec![[0.8, 0.7, 0.6]; p],
        mask: vec![1; p],
        normal: vec![[0.0, 0.0, 1.0]; p],
        ..Default::default()
    };
    match kind {
        Kind::Adaptive => {
            for ty in (0..res).step_by(16) {
                for tx in (0..res).step_by(16) {
                    if rng.below(2) == 0 {
                        let n = 18 + rng.below(13) as u32;
                        push_block(
                            &mut m,
                            &mut rng,
                            rect_pixels(res, tx, ty, 16, 16),
                            n,
                            [tx, ty, 16, 16],
                            false,
                        );
                    } else {
                        for (dx, dy) in [(0, 0), (8, 0), (0, 8), (8, 8)] {
                            let n = 5 + rng.below(11) as u32;
                            let (x, y) = (tx + dx, ty + dy);
                            push_block(
                                &mut m,
                                &mut rng,
                                rect_pixels(res, x, y, 8, 8),
                                n,
                                [x, y, 8, 8],
                                false,
                            );
                        }
                    }
                }
            }
        }
        Kind::Fixed { size, n } => {
            for y in (0..res).step_by(size as usize) {
                for x in (0..res).step_by(size as usize) {
                    push_block(
                        &mut m,
                        &mut rng,
                        rect_pixels(res, x, y, size, size),
                        n,
                        [x, y, size, size],
                        false,
                    );
                }
            }
        }
        Kind::Global => {
            push_block(
                &mut m,
                &mut rng,
                rect_pixels(res, 0, 0, res, res),
                N_GLOBAL,
                [0, 0, res, res],
                false,
            );
        }
        Kind::Dense => {
            push_block(
                &mut m,
                &mut rng,
                rect_pixels(res, 0, 0, res, res),
                lights as u32,
                [0, 0, res, res],
                true,
            );
        }
    }
    m
}

struct Row {
    name: String,
    res: u32,
    cost_total: u64,
    cost_per_pixel: f64,
    /// Median frame time (timestamps on hardware, submit → done on a CPU adapter).
    frame_ms: f64,
    /// Median frame time from timestamps, where the adapter has them.
    ts_ms: Option<f64>,
    /// Each stage alone, submit → done, best of 7.
    stage_ms: [f64; 5],
    /// Each stage alone, process CPU time (CPU adapters), best of 7: the work, whatever the
    /// load of a shared machine.
    stage_cpu_ms: Option<[f64; 5]>,
    /// GB/s of the pass-3 `surface` dispatches (kept U, slot table, image writes).
    surface_gbs: f64,
    /// GB/s of pass 2 (kept rows of W, coefficient writes).
    coeffs_gbs: f64,
    /// Bytes of pass 3 `surface` and of pass 2.
    surface_bytes: u64,
    block_bytes: u64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// CPU time of this process (all threads, so llvmpipe's workers too) in milliseconds, from
/// `/proc/self/task/*/schedstat` (nanoseconds on the CPU); `None` where that is not readable.
fn process_cpu_ms() -> Option<f64> {
    let mut ns = 0u64;
    for t in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok()?;
        ns += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-6)
}

/// lavapipe's timestamps do not bracket the work of a pass: on a CPU adapter, time frames
/// submit → done; elsewhere use the timestamps where the adapter has them.
fn bench_model(
    c: &mut Criterion,
    gpu: &Gpu,
    env: &render::Environment,
    kind: Kind,
    res: u32,
    rows: &mut Vec<Row>,
) {
    let model = synthetic(kind, res, 7 + res as u64);
    let mut r = match Relighter::new(&gpu.device, &gpu.queue, &model, env) {
        Ok(r) => r,
        Err(e) => {
            println!("{} {res}²: skipped ({e})", kind.name());
            return;
        }
    };
    drop(model);
    let params = FrameParams::default();
    let (dev, q) = (&gpu.device, &gpu.queue);
    let cpu_adapter = gpu.adapter_info.device_type == wgpu::DeviceType::Cpu;
    let mut group = c.benchmark_group(format!("frame/{}", kind.name()));
    group.sample_size(10);
    group.warm_up_time(Duration::from_millis(200));
    group.measurement_time(Duration::from_secs(2));
    let mut yaw = 0.0f32;
    group.bench_function(format!("{res}x{res}"), |b| {
        b.iter_custom(|iters| {
            let mut total = 0.0;
            for _ in 0..iters {
                yaw += 1.0;
                let s = r
                    .render(
                        dev,
                        q,
                        &FrameParams {
                            yaw_deg: yaw,
                            ..params
                        },
                    )
                    .expect("frame");
                total += s.frame_ms(cpu_adapter);
            }
            Duration::from_secs_f64(total * 1e-3)
        })
    });
    group.finish();
    // Our own median of a few frames for the summary, and each stage on its own.
    let mut times = Vec::new();
    let mut ts = Vec::new();
    let mut last = None;
    for i in 0..7 {
        let s = r
            .render(
                dev,
                q,
                &FrameParams {
                    yaw_deg: 10.0 * i as f32,
                    ..params
                },
            )
            .expect("frame");
        times.push(s.frame_ms(cpu_adapter));
        if let Some(t) = s.gpu_ms {
            ts.push(t);
        }
        last = Some(s);
    }
    let s = last.expect("frames ran");
    let stage_ms = r.profile_stages(dev, q, &params, 7).expect("stages");
    let surface_gbs = r.surface_bytes() as f64 / (stage_ms[2] * 1e-3) / 1e9;
    let coeffs_gbs = r.block_bytes() as f64 / (stage_ms[1] * 1e-3) / 1e9;
    let stage_cpu_ms = (cpu_adapter && process_cpu_ms().is_some()).then(|| {
        r.profile_stages_with_clock(dev, q, &params, 7, &mut || {
            process_cpu_ms().unwrap_or(f64::NAN)
        })
        .expect("stages")
    });
    let (surface_bytes, block_bytes) = (r.surface_bytes(), r.block_bytes());
    rows.push(Row {
        name: kind.name(),
        res,
        cost_total: s.cost_total,
        cost_per_pixel: s.cost_per_pixel,
        frame_ms: median(&mut times),
        ts_ms: (!ts.is_empty()).then(|| median(&mut ts)),
        stage_ms,
        stage_cpu_ms,
        surface_gbs,
        coeffs_gbs,
        surface_bytes,
        block_bytes,
    });
}

/// GB/s (read + write) of the plain copy shader over `bytes`: from timestamps on hardware,
/// submit → done on a CPU adapter, best of 7; and on a CPU adapter, GB/s per process
/// CPU-second (the work, whatever the load).
fn copy_roofline(gpu: &Gpu, bytes: u64) -> Option<(f64, Option<f64>)> {
    use wgpu::util::DeviceExt;
    let dev = &gpu.device;
    if !dev.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
        return None;
    }
    let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("copy.wgsl"),
        source: wgpu::ShaderSource::Wgsl(render::shaders::COPY.into()),
    });
    let pipeline = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("copy"),
        layout: None,
        module: &module,
        entry_point: Some("copy"),
        compilation_options: Default::default(),
        cache: None,
    });
    let src = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("copy src"),
        contents: &vec![1u8; bytes as usize],
        usage: wgpu::BufferUsages::STORAGE,
    });
    let dst = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("copy dst"),
        size: bytes,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("copy"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: src.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: dst.as_entire_binding(),
            },
        ],
    });
    let set = dev.create_query_set(&wgpu::QuerySetDescriptor {
        label: Some("copy timestamps"),
        ty: wgpu::QueryType::Timestamp,
        count: 2,
    });
    let resolve = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("resolve"),
        size: 16,
        usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let read = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("read"),
        size: 16,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let groups = (bytes / 16).div_ceil(256) as u32;
    let max = dev.limits().max_compute_workgroups_per_dimension;
    let (x, y) = (groups.min(max), groups.div_ceil(groups.min(max)));
    let cpu_adapter = gpu.adapter_info.device_type == wgpu::DeviceType::Cpu;
    let mut best = f64::MAX;
    let mut best_cpu = f64::MAX;
    for _ in 0..7 {
        let mut enc = dev.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("copy"),
                timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                    query_set: &set,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }),
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
        enc.resolve_query_set(&set, 0..2, &resolve, 0);
        enc.copy_buffer_to_buffer(&resolve, 0, &read, 0, 16);
        let cmd = enc.finish();
        let cpu0 = process_cpu_ms();
        let started = std::time::Instant::now();
        gpu.queue.submit([cmd]);
        dev.poll(wgpu::PollType::wait_indefinitely()).expect("poll");
        let wall = started.elapsed().as_secs_f64() * 1e3;
        if let (Some(a), Some(b)) = (cpu0, process_cpu_ms()) {
            best_cpu = best_cpu.min(b - a);
        }
        read.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        dev.poll(wgpu::PollType::wait_indefinitely()).expect("poll");
        let t: Vec<u64> =
            bytemuck::cast_slice(&read.slice(..).get_mapped_range().expect("map")).to_vec();
        read.unmap();
        let ms = (t[1] - t[0]) as f64 * gpu.queue.get_timestamp_period() as f64 * 1e-6;
        best = best.min(if cpu_adapter { wall } else { ms });
    }
    let gbs = |ms: f64| 2.0 * bytes as f64 / (ms * 1e-3) / 1e9;
    Some((
        gbs(best),
        (cpu_adapter && best_cpu < f64::MAX).then(|| gbs(best_cpu)),
    ))
}

fn r_squared(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my).powi(2)).sum();
    sxy * sxy / (sxx * syy)
}

fn main() {
    let pref = if std::env::var("RELIGHT_BENCH_HW").is_ok() {
        AdapterPreference::HighPerformance
    } else {
        AdapterPreference::Software
    };
    let gpu = Gpu::new(pref).expect("a GPU adapter (lavapipe in CI)");
    let cpu_adapter = gpu.adapter_info.device_type == wgpu::DeviceType::Cpu;
    println!(
        "adapter: {} ({:?}, {:?}), timestamps: {}, frame time from {}",
        gpu.adapter_info.name,
        gpu.adapter_info.backend,
        gpu.adapter_info.device_type,
        gpu.device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY),
        if cpu_adapter {
            "submit → done"
        } else {
            "timestamps"
        }
    );
    // An env cube of 4 R texels per edge (pass 1 splats every env texel each frame).
    let env = sky_environment(&SkyParams::default()).resampled(4 * CUBE as usize);
    let mut c = Criterion::default().configure_from_args();
    let mut rows = Vec::new();
    let mut sizes: Vec<u32> = match std::env::var("RELIGHT_BENCH_SIZES") {
        Ok(v) => v
            .split(',')
            .map(|x| {
                x.trim()
                    .parse()
                    .expect("RELIGHT_BENCH_SIZES: comma-separated sizes")
            })
            .collect(),
        Err(_) => vec![128, 256, 512],
    };
    if std::env::var("RELIGHT_BENCH_1024").is_ok() && !sizes.contains(&1024) {
        sizes.push(1024);
    }
    // The roofline before and after the models (the machine may be shared): the best of both.
    let copy_before = copy_roofline(&gpu, 64 << 20);
    for &res in &sizes {
        bench_model(&mut c, &gpu, &env, Kind::Adaptive, res, &mut rows);
        bench_model(&mut c, &gpu, &env, Kind::Global, res, &mut rows);
        bench_model(
            &mut c,
            &gpu,
            &env,
            Kind::Fixed { size: 8, n: 16 },
            res,
            &mut rows,
        );
        if res <= 256 {
            bench_model(&mut c, &gpu, &env, Kind::Dense, res, &mut rows);
        }
    }
    c.final_summary();

    println!(
        "\nR = {CUBE} (l = {}), N = {N_GLOBAL}, env cube {}; cost = Σ n_i (N + p_i) multiply-adds per channel (×3 for RGB)",
        6 * CUBE * CUBE,
        4 * CUBE
    );
    let copy_after = copy_roofline(&gpu, 64 << 20);
    let best_of = |f: fn(&(f64, Option<f64>)) -> Option<f64>| {
        [copy_before, copy_after]
            .iter()
            .flatten()
            .filter_map(f)
            .reduce(f64::max)
    };
    let copy = best_of(|c| Some(c.0));
    let copy_cpu = best_of(|c| c.1);
    println!(
        "{:<12} {:>6} {:>11} {:>7} {:>9} {:>8} | {:>7} {:>7} {:>8} {:>6} {:>7} | {:>9} {:>6} | {:>9} {:>6}",
        "model",
        "res",
        "cost",
        "c/p",
        "frame ms",
        "ts ms",
        "light",
        "coeffs",
        "surface",
        "bg",
        "output",
        "surf GB/s",
        "/copy",
        "coef GB/s",
        "/copy"
    );
    let pct = |g: f64| copy.map_or(f64::NAN, |c| 100.0 * g / c);
    for r in &rows {
        let p = r.stage_ms;
        println!(
            "{:<12} {:>6} {:>11} {:>7.1} {:>9.3} {:>8.3} | {:>7.3} {:>7.3} {:>8.3} {:>6.3} {:>7.3} | {:>9.2} {:>5.0}% | {:>9.2} {:>5.0}%",
            r.name,
            format!("{}²", r.res),
            r.cost_total,
            r.cost_per_pixel,
            r.frame_ms,
            r.ts_ms.unwrap_or(f64::NAN),
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            r.surface_gbs,
            pct(r.surface_gbs),
            r.coeffs_gbs,
            pct(r.coeffs_gbs),
        );
    }
    match copy {
        Some(c) => println!(
            "copy roofline (copy.wgsl, 64 MiB, read + write, best of before and after the models): {c:.2} GB/s"
        ),
        None => println!("copy roofline: no timestamp queries on this adapter"),
    }
    if let Some(cc) = copy_cpu {
        println!(
            "\nthe same passes by process CPU time (the work, independent of other load on a shared machine); copy {cc:.2} GB/s per CPU-second"
        );
        println!(
            "{:<12} {:>6} | {:>7} {:>7} {:>8} {:>6} {:>7} | {:>9} {:>6} | {:>9} {:>6}",
            "model",
            "res",
            "light",
            "coeffs",
            "surface",
            "bg",
            "output",
            "surf GB/s",
            "/copy",
            "coef GB/s",
            "/copy"
        );
        for r in &rows {
            let Some(p) = r.stage_cpu_ms else { continue };
            let gbs = |bytes: u64, ms: f64| bytes as f64 / (ms * 1e-3) / 1e9;
            let (sg, cg) = (gbs(r.surface_bytes, p[2]), gbs(r.block_bytes, p[1]));
            println!(
                "{:<12} {:>6} | {:>7.3} {:>7.3} {:>8.3} {:>6.3} {:>7.3} | {:>9.2} {:>5.0}% | {:>9.2} {:>5.0}%",
                r.name,
                format!("{}²", r.res),
                p[0],
                p[1],
                p[2],
                p[3],
                p[4],
                sg,
                100.0 * sg / cc,
                cg,
                100.0 * cg / cc
            );
        }
    }
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.cost_total as f64, r.frame_ms))
        .collect();
    println!(
        "\ntime vs cost, straight line over all {} runs: r² = {:.4} (whole frame)",
        pts.len(),
        r_squared(&pts)
    );
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.cost_total as f64, r.stage_ms[1] + r.stage_ms[2]))
        .collect();
    println!(
        "time vs cost, passes 2 + 3 alone: r² = {:.4}",
        r_squared(&pts)
    );
    let cpu_pts: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            r.stage_cpu_ms
                .map(|p| (r.cost_total as f64, p.iter().sum::<f64>()))
        })
        .collect();
    if cpu_pts.len() == rows.len() {
        println!(
            "time vs cost by process CPU time, every stage: r² = {:.4}",
            r_squared(&cpu_pts)
        );
    }
    let find = |name: &str, res: u32| rows.iter().find(|r| r.name == name && r.res == res);
    println!("\nspeed-up of adaptive (measured / cost model = fraction cashed in):");
    for &res in &sizes {
        for base in ["global_pca", "dense_TL", "fixed8_n16"] {
            if let (Some(a), Some(b)) = (find("adaptive", res), find(base, res)) {
                let predicted = b.cost_total as f64 / a.cost_total as f64;
                let measured = b.frame_ms / a.frame_ms;
                let passes = (b.stage_ms[1] + b.stage_ms[2]) / (a.stage_ms[1] + a.stage_ms[2]);
                let target = matches!((base, res), ("global_pca", 512) | ("dense_TL", 256));
                let by_cpu = match (a.stage_cpu_ms, b.stage_cpu_ms) {
                    (Some(x), Some(y)) => {
                        let frame = y.iter().sum::<f64>() / x.iter().sum::<f64>();
                        let passes = (y[1] + y[2]) / (x[1] + x[2]);
                        format!(
                            "; by CPU time {frame:6.2}× all stages ({:3.0} %), {passes:6.2}× passes 2 + 3 ({:3.0} %)",
                            100.0 * frame / predicted,
                            100.0 * passes / predicted
                        )
                    }
                    _ => String::new(),
                };
                println!(
                    "  over {base:<10} at {res}²: predicted {predicted:6.2}×, measured {measured:6.2}× whole frame ({:3.0} %), {passes:6.2}× passes 2 + 3 ({:3.0} %){by_cpu}{}",
                    100.0 * measured / predicted,
                    100.0 * passes / predicted,
                    if target { "  [target ≥ 80 %]" } else { "" }
                );
            }
        }
    }
}
