//! `relight bake` interrupted and resumed: a real bake killed mid-way (SIGKILL, then SIGINT as
//! Ctrl-C sends it) leaves the previous model untouched and its finished tiles in
//! `OUT.partial/`; `--resume` refuses other inputs, and finishes with the model an
//! uninterrupted bake writes, bit for bit apart from the timings in its metadata.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Slow enough (16 sub-texel samples) that the 16 tiles of 16×16 take seconds, small enough to
/// bake three times in a test.
const BAKE: [&str; 13] = [
    "bake",
    "default",
    "--res",
    "64",
    "--cube",
    "8",
    "--tile",
    "16",
    "--texel-samples",
    "16",
    "--seed",
    "3",
    "-q",
];
const TILES: usize = 16;

fn relight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_relight"))
}

fn bake(out: &Path, extra: &[&str]) -> Output {
    relight()
        .args(BAKE)
        .args(extra)
        .arg("-o")
        .arg(out)
        .output()
        .expect("the relight binary runs")
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "bake failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn spawn(out: &Path, extra: &[&str]) -> Child {
    relight()
        .args(BAKE)
        .args(extra)
        .arg("-o")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the relight binary starts")
}

/// Saved tile files under `partial` (every pass).
fn tiles(partial: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![partial.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                stack.push(p);
            } else if name.starts_with('t') && name.ends_with(".bin") {
                out.push(p);
            }
        }
    }
    out
}

/// Waits until `partial` holds at least `n` tiles, then stops `child` with `signal`; returns
/// the tiles saved. Fails if the bake ends first.
fn interrupt(mut child: Child, partial: &Path, n: usize, signal: &str) -> usize {
    let t0 = Instant::now();
    while tiles(partial).len() < n {
        if let Some(status) = child.try_wait().expect("polling the bake") {
            panic!("the bake ended ({status}) before {n} tiles were saved: make it slower");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "no {n} tiles after 300 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    if signal == "KILL" {
        child.kill().expect("SIGKILL");
    } else {
        let ok = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(child.id().to_string())
            .status()
            .expect("kill(1) runs")
            .success();
        assert!(ok, "kill -{signal} failed");
    }
    let status = child.wait().expect("waiting for the bake");
    assert!(!status.success(), "the bake finished before the signal");
    let saved = tiles(partial).len();
    assert!(
        saved < TILES,
        "all {saved} tiles were saved: the signal came too late"
    );
    saved
}

/// The metadata without what legitimately differs between runs: timings, flop and ray counts
/// and the checkpoint's own statistics.
fn stable_meta(meta: &str) -> Value {
    let mut v: Value = serde_json::from_str(meta).expect("meta is JSON");
    let o = v.as_object_mut().expect("meta is an object");
    for k in ["seconds", "rays", "checkpoint"] {
        o.remove(k);
    }
    if let Some(r) = o.get_mut("report").and_then(Value::as_object_mut) {
        // Timings and counted flops: the work this run did, not what it made.
        r.remove("seconds");
        r.remove("flops");
    }
    if let Some(effects) = o.get_mut("effects").and_then(Value::as_array_mut) {
        for e in effects.iter_mut().filter_map(Value::as_object_mut) {
            e.remove("seconds");
            e.remove("rays");
        }
    }
    v
}

fn meta(m: &compress::Model) -> Value {
    serde_json::from_str(&m.meta_json).expect("meta is JSON")
}

#[test]
fn a_killed_bake_resumes_to_the_uninterrupted_model() {
    let dir = std::env::temp_dir().join(format!("relight-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();

    let reference = dir.join("ref.relight");
    ok(bake(&reference, &[]));
    assert!(
        !dir.join("ref.relight.partial").exists(),
        "a finished bake deletes its partial work"
    );

    let out = dir.join("out.relight");
    let previous = b"the previous model, which an interrupted bake must not touch";
    std::fs::write(&out, previous).unwrap();
    let partial = dir.join("out.relight.partial");

    // 1. SIGKILL once a few tiles are saved.
    let first = interrupt(spawn(&out, &[]), &partial, 3, "KILL");
    assert_eq!(std::fs::read(&out).unwrap(), previous);
    assert!(partial.join("manifest.json").exists());
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    // SIGKILL leaves the lock file naming the dead bake; the next bake takes it over.
    assert_eq!(
        names,
        [
            "out.relight",
            "out.relight.lock",
            "out.relight.partial",
            "ref.relight"
        ],
        "only the two models, the partial work and the dead bake's lock"
    );

    // 2. Resuming with other inputs is refused, naming what differs, and keeps the work.
    for (extra, what) in [
        (&["--tolerance", "0.1"][..], "compress settings"),
        (&["--camera-samples", "2"][..], "bake settings"),
    ] {
        let o = bake(&out, &[&["--resume"][..], extra].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "--resume {extra:?} must be refused");
        assert!(
            err.contains(what) && err.contains("out.relight.partial") && !err.contains("panicked"),
            "--resume {extra:?}: {err}"
        );
        assert_eq!(tiles(&partial).len(), first);
    }
    assert_eq!(std::fs::read(&out).unwrap(), previous);

    // 3. Resume, and interrupt that with SIGINT (what Ctrl-C sends) two tiles later.
    let second = interrupt(spawn(&out, &["--resume"]), &partial, first + 2, "INT");
    assert!(second >= first + 2);
    assert_eq!(std::fs::read(&out).unwrap(), previous);

    // 4. Resume to the end.
    ok(bake(&out, &["--resume"]));
    assert!(
        !partial.exists(),
        "the finished bake deletes its partial work"
    );
    assert!(
        !dir.join("out.relight.lock").exists(),
        "the finished bake removes its lock"
    );

    let want = compress::Model::read(&reference).unwrap();
    let got = compress::Model::read(&out).unwrap();
    let ck = &meta(&got)["checkpoint"];
    assert_eq!(ck["resumed"], true);
    assert_eq!(ck["basis_reused"], 1);
    assert_eq!(ck["mu_reused"], 1);
    let reused = ck["tiles_reused"].as_u64().unwrap() as usize;
    assert!(
        reused >= second,
        "{reused} tiles reused, {second} were saved"
    );
    assert_eq!(ck["damaged"], Value::Array(vec![]));
    let rays = |m: &compress::Model| meta(m)["rays"].as_u64().unwrap();
    assert!(
        rays(&got) < rays(&want),
        "the last resume traced {} rays, an uninterrupted bake {}",
        rays(&got),
        rays(&want)
    );
    assert_eq!(stable_meta(&got.meta_json), stable_meta(&want.meta_json));
    let strip = |m: &compress::Model| {
        let mut m = m.clone();
        m.meta_json.clear();
        m.to_bytes()
    };
    assert!(
        strip(&got) == strip(&want),
        "the resumed model differs from the uninterrupted one"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resume_without_saved_work_bakes_from_the_start() {
    let dir = std::env::temp_dir().join(format!("relight-resume-none-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("m.relight");
    let o = relight()
        .args([
            "bake", "default", "--res", "16", "--cube", "2", "--resume", "-o",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("nothing to resume"), "{err}");
    let m = compress::Model::read(&out).unwrap();
    assert_eq!(meta(&m)["checkpoint"]["resumed"], false);
    // --resume with --raw (whose T is traced in memory, never saved) is refused by the CLI.
    let o = relight()
        .args([
            "bake", "default", "--res", "16", "--cube", "2", "--resume", "--raw",
        ])
        .arg(dir.join("t.npy"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--raw"));
    let _ = std::fs::remove_dir_all(&dir);
}
