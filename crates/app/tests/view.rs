//! `relight view` in a real window: under Xvfb on lavapipe, the app renders a tiny model, saves
//! the window and reports its counters. The screenshots must not be blank, the relit image must
//! change when the light turns, the overlay must draw block boundaries in its palette, the app
//! must relight only when the light changed, and a drag must not re-upload the model.
//!
//! Without `xvfb-run` the test fails, unless `RELIGHT_NO_GPU=1` says there is no GPU to test on.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A scripted window run may take this long on a loaded machine before it counts as hung.
const RUN_TIMEOUT: Duration = Duration::from_secs(240);

fn tmp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("relight-view-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn has_xvfb() -> bool {
    Command::new("sh")
        .args(["-c", "command -v xvfb-run"])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Runs `cmd`, killing it after [`RUN_TIMEOUT`]; returns its stderr.
fn run(mut cmd: Command, what: &str) -> String {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > RUN_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish in {RUN_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    if let Some(mut s) = child.stderr.take() {
        use std::io::Read;
        let _ = s.read_to_string(&mut err);
    }
    assert!(status.success(), "{what} failed ({status}):\n{err}");
    assert!(!err.contains("panicked"), "{what} panicked:\n{err}");
    err
}

/// A binary PPM (P6) as the app writes it.
struct Shot {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Shot {
    fn read(path: &Path) -> Shot {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut fields = Vec::new();
        let mut pos = 0;
        while fields.len() < 4 {
            while bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            let start = pos;
            while !bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            fields.push(String::from_utf8_lossy(&bytes[start..pos]).to_string());
        }
        assert_eq!(fields[0], "P6", "{} is not a binary PPM", path.display());
        assert_eq!(fields[3], "255");
        let (width, height) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
        let rgb = bytes[pos + 1..].to_vec();
        assert_eq!(
            rgb.len(),
            width * height * 3,
            "{} is truncated",
            path.display()
        );
        Shot { width, height, rgb }
    }

    fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Pixels of the integer rectangle `[x0, x1) × [y0, y1)`.
    fn region(&self, r: [usize; 4]) -> Vec<[u8; 3]> {
        assert!(
            r[2] <= self.width && r[3] <= self.height,
            "rect {r:?} outside the window"
        );
        let mut out = Vec::with_capacity((r[2] - r[0]) * (r[3] - r[1]));
        for y in r[1]..r[3] {
            for x in r[0]..r[2] {
                out.push(self.pixel(x, y));
            }
        }
        out
    }
}

/// The relit image's rectangle in window pixels, shrunk by 2 pixels on each side.
fn image_rect(stats: &Value) -> [usize; 4] {
    let r = stats["image_rect_px"]
        .as_array()
        .unwrap_or_else(|| panic!("no image_rect_px in {stats}"));
    let v: Vec<usize> = r.iter().map(|x| x.as_f64().unwrap() as usize).collect();
    assert!(
        v[2] > v[0] + 20 && v[3] > v[1] + 20,
        "image rect {v:?} is tiny"
    );
    [v[0] + 2, v[1] + 2, v[2] - 2, v[3] - 2]
}

fn palette(stats: &Value) -> Vec<[u8; 3]> {
    stats["overlay_colors"]
        .as_array()
        .expect("overlay_colors")
        .iter()
        .map(|c| {
            let c: Vec<u8> = c
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect();
            [c[0], c[1], c[2]]
        })
        .collect()
}

fn overlay_pixels(px: &[[u8; 3]], palette: &[[u8; 3]]) -> usize {
    px.iter()
        .filter(|p| {
            palette
                .iter()
                .any(|c| (0..3).all(|k| (p[k] as i32 - c[k] as i32).abs() <= 2))
        })
        .count()
}

struct View {
    shot: Shot,
    stats: Value,
}

fn view(dir: &Path, model: &Path, name: &str, extra: &[&str]) -> View {
    let shot = dir.join(format!("{name}.ppm"));
    let stats = dir.join(format!("{name}.json"));
    let mut cmd = Command::new("xvfb-run");
    cmd.args(["-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_relight"))
        .arg("view")
        .arg(model)
        .args(["--window", "1200x760", "--frames", "6", "--screenshot"])
        .arg(&shot)
        .arg("--stats-json")
        .arg(&stats)
        .args(extra)
        .env("XDG_CACHE_HOME", dir.join("cache"));
    run(cmd, &format!("relight view ({name})"));
    let stats: Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats json")).expect("JSON");
    View {
        shot: Shot::read(&shot),
        stats,
    }
}

#[test]
fn view_renders_turns_the_light_and_draws_the_subdivision() {
    if render::gpu_tests_disabled() {
        eprintln!("RELIGHT_NO_GPU=1: skipping the Xvfb window test");
        return;
    }
    assert!(
        has_xvfb(),
        "xvfb-run is missing: install xvfb (and mesa-vulkan-drivers), or set RELIGHT_NO_GPU=1"
    );
    let dir = tmp_dir();
    let model = dir.join("tiny.relight");
    let mut bake = Command::new(env!("CARGO_BIN_EXE_relight"));
    bake.args([
        "bake", "default", "--res", "48", "--cube", "8", "--quiet", "-o",
    ])
    .arg(&model);
    run(bake, "relight bake");

    let a = view(&dir, &model, "yaw0", &["--yaw", "0"]);
    let b = view(&dir, &model, "yaw120", &["--yaw", "120"]);
    let c = view(
        &dir,
        &model,
        "overlay",
        &["--yaw", "0", "--overlay", "--simulate-drag"],
    );
    let d = view(
        &dir,
        &model,
        "truncated",
        &["--yaw", "0", "--accuracy", "0.2"],
    );

    // The window is the size asked for and the model is the one baked.
    assert_eq!(a.stats["width"], 48);
    assert!(
        a.shot.width >= 1000 && a.shot.height >= 600,
        "{}×{}",
        a.shot.width,
        a.shot.height
    );
    let rect = image_rect(&a.stats);
    assert_eq!(rect, image_rect(&b.stats), "the image moved between runs");

    // Not blank: the relit region has structure, not one flat colour.
    let pa = a.shot.region(rect);
    let mean = |px: &[[u8; 3]]| {
        px.iter()
            .map(|p| p.iter().map(|&v| v as f64).sum::<f64>() / 3.0)
            .sum::<f64>()
            / px.len() as f64
    };
    let m = mean(&pa);
    let var = pa
        .iter()
        .map(|p| (p.iter().map(|&v| v as f64).sum::<f64>() / 3.0 - m).powi(2))
        .sum::<f64>()
        / pa.len() as f64;
    assert!(
        var.sqrt() > 8.0,
        "relit image is nearly flat: mean {m:.1}, std {:.2}",
        var.sqrt()
    );
    assert!(m > 10.0, "relit image is black: mean {m:.1}");

    // Turning the light by 120° changes the relit image.
    let pb = b.shot.region(rect);
    let diff = pa
        .iter()
        .zip(&pb)
        .map(|(p, q)| {
            (0..3)
                .map(|k| (p[k] as f64 - q[k] as f64).abs())
                .sum::<f64>()
                / 3.0
        })
        .sum::<f64>()
        / pa.len() as f64;
    assert!(
        diff > 3.0,
        "yaw 0 and yaw 120 give almost the same image (mean |Δ| {diff:.2})"
    );

    // Without a light change there is no relight pass per frame.
    let frames = a.stats["frames"].as_u64().unwrap();
    let relights = a.stats["relights"].as_u64().unwrap();
    assert!(frames >= 6, "only {frames} frames rendered");
    assert!(
        (1..=2).contains(&relights),
        "{relights} relight passes in {frames} frames with a still light"
    );

    // Run-time truncation drops bases: the frame costs less and the image changes.
    let cost = |v: &View| v.stats["cost_per_pixel"].as_f64().expect("cost_per_pixel");
    assert!(
        cost(&d) < 0.9 * cost(&a),
        "dropping 20 % of each block's energy left c/p at {} (full model {})",
        cost(&d),
        cost(&a)
    );
    let pd = d.shot.region(image_rect(&d.stats));
    assert!(pa != pd, "truncating the bases did not change the image");

    // The overlay draws block boundaries in its palette; without it those colours are absent.
    let pal = palette(&c.stats);
    assert_eq!(c.stats["overlay"], true);
    let on = overlay_pixels(&c.shot.region(image_rect(&c.stats)), &pal);
    let off = overlay_pixels(&pa, &pal);
    let blocks = c.stats["blocks"].as_u64().unwrap() as usize;
    assert!(blocks >= 4, "the tiny model has {blocks} blocks");
    assert!(
        on > 20 * blocks && on > 10 * off.max(1),
        "overlay pixels: {on} with the overlay, {off} without ({blocks} blocks)"
    );

    // The drag turned the light and relit, uploading one uniform per pass and not the model.
    let drag = &c.stats["drag"];
    let (before, after) = (&drag["before"], &drag["after"]);
    let num = |v: &Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("drag.{k} missing in {}", c.stats))
    };
    let turned = (num(after, "yaw_deg") - num(before, "yaw_deg")).abs();
    assert!(turned > 5.0, "the drag turned the light by only {turned}°");
    let passes = num(after, "relights") - num(before, "relights");
    let writes = num(after, "buffer_writes") - num(before, "buffer_writes");
    let bytes = num(after, "bytes_written") - num(before, "bytes_written");
    assert!(passes >= 2.0, "the drag caused {passes} relight passes");
    assert!(
        writes <= passes,
        "the drag made {writes} buffer writes for {passes} passes: more than the uniforms"
    );
    let factors = c.stats["model_factor_bytes"].as_f64().unwrap();
    assert!(
        bytes <= 256.0 * passes && bytes < factors / 10.0,
        "the drag uploaded {bytes} bytes (model factors: {factors})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
