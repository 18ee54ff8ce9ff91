//! [`compress::memory_estimate`] against the real peak of resident memory (Linux
//! `/proc/self`; this test binary's only test, so nothing else allocates meanwhile). Resident
//! memory rather than a counting allocator: faer's matrix products reserve large workspaces
//! that are never touched.

mod common;

use compress::{CompressSettings, Method, compress, memory_estimate, memory_estimate_for};

/// `VmHWM` / `VmRSS` of this process (bytes).
fn status(key: &str) -> anyhow::Result<usize> {
    let s = std::fs::read_to_string("/proc/self/status")?;
    let line = s
        .lines()
        .find(|l| l.starts_with(key))
        .ok_or_else(|| anyhow::anyhow!("no {key}"))?;
    let kb: usize = line
        .trim_start_matches(key)
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()?;
    Ok(kb * 1024)
}

/// The configurations measured: image side, cubemap R, method.
const CASES: [(usize, usize, Method); 6] = [
    (32, 4, Method::Adaptive),
    (48, 6, Method::Adaptive),
    (64, 8, Method::Adaptive),
    (48, 6, Method::Blocks(8)),
    (48, 6, Method::Cpca(16)),
    (48, 6, Method::Global),
];

fn settings(method: Method) -> CompressSettings {
    CompressSettings {
        method,
        tile: 32,
        ..Default::default()
    }
}

/// Child process: one compression of case `MEMORY_CASE` after a tiny warm-up (thread pool,
/// product workspaces), printing the growth of the resident high-water mark beyond what the
/// process and the source held (`/proc/self/clear_refs` with 5 resets the mark). A fresh
/// process per case, so no case reuses memory another freed. Ignored: only [`peak_of`] runs it.
#[test]
#[ignore = "the child process of the memory tests, run by peak_of with MEMORY_CASE set"]
fn child_peak() -> anyhow::Result<()> {
    let case = std::env::var("MEMORY_CASE")
        .map_err(|_| anyhow::anyhow!("child_peak runs only as peak_of's child (MEMORY_CASE)"))?;
    let (w, r, method) = CASES[case.parse::<usize>()?];
    let warm = common::structured(8, 8, 2, 40.0);
    compress(&warm, &CompressSettings::default(), &|_| {})?;
    let src = common::structured(w, w, r, 40.0);
    std::fs::write("/proc/self/clear_refs", "5")?;
    let base = status("VmRSS:")?;
    let (m, _) = compress(&src, &settings(method), &|_| {})?;
    let peak = status("VmHWM:")?.saturating_sub(base);
    println!("PEAK {peak} N {}", m.n_global);
    Ok(())
}

fn peak_of(case: usize) -> anyhow::Result<(usize, usize)> {
    let out = std::process::Command::new(std::env::current_exe()?)
        .args([
            "--exact",
            "child_peak",
            "--ignored",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("MEMORY_CASE", case.to_string())
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find_map(|l| l.find("PEAK ").map(|i| &l[i..]))
        .ok_or_else(|| anyhow::anyhow!("child printed no peak: {text}"))?;
    let f: Vec<&str> = line.split_whitespace().collect();
    Ok((f[1].parse()?, f[3].parse()?))
}

#[test]
fn estimate_bounds_the_peak_and_is_within_2_5x_for_the_real_n() -> anyhow::Result<()> {
    let mut last = 0;
    for (case, &(w, r, method)) in CASES.iter().enumerate() {
        let (peak, n) = peak_of(case)?;
        let s = settings(method);
        let est = memory_estimate(&s, w, w, 6 * r * r);
        let est_n = memory_estimate_for(&s, w, w, 6 * r * r, n);
        eprintln!(
            "{w}² R {r} {method}: N {n}, peak {:.2} MB, estimate {:.2} MB ({:.2}×), with the real N {:.2} MB ({:.2}×)",
            peak as f64 / 1e6,
            est as f64 / 1e6,
            est as f64 / peak as f64,
            est_n as f64 / 1e6,
            est_n as f64 / peak as f64,
        );
        // The bound (N at its largest, min(l, s)) is never below the peak ...
        assert!(est as usize >= peak, "estimate {est} below the peak {peak}");
        assert!(est >= est_n);
        // ... and with the N the compression found, the model is within 2.5× of it, plus
        // 2 MiB: the resident peak moves with the threads' allocation timing and the build
        // profile's temporaries, most on fixed blocks (charged the quadtree's copies) and on
        // the smallest case, whose peak is only a few MB.
        assert!(
            est_n as usize >= peak && est_n as f64 <= 2.5 * peak as f64 + 2.0 * 1048576.0,
            "estimate {est_n} for N = {n} vs the peak {peak}"
        );
        if method == Method::Adaptive {
            assert!(est > last, "not monotone in the size");
            last = est;
        }
    }
    Ok(())
}
