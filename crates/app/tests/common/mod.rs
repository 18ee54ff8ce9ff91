//! Helpers of the hostile-input tests (`nothing_lost.rs`, `messages.rs`): running the binary,
//! temporary folders, and small models baked once per test.

#![allow(dead_code, reason = "each test file uses its own part")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `relight` binary.
pub(crate) fn relight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_relight"))
}

/// Runs `relight args`.
pub(crate) fn run(args: &[&str]) -> Output {
    relight()
        .args(args)
        .output()
        .expect("the relight binary runs")
}

/// Runs `relight args` under `bash` with a file-size limit of `kib` KiB (`ulimit -f`) and
/// SIGXFSZ ignored: a write past it fails with EFBIG, as a full disk fails with ENOSPC.
pub(crate) fn run_with_file_limit(kib: u32, args: &[&str]) -> Output {
    Command::new("bash")
        .arg("-c")
        .arg(format!("trap '' XFSZ; ulimit -f {kib}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_relight"))
        .args(args)
        .output()
        .expect("bash runs")
}

/// stderr of a run that must fail cleanly (an error, not a panic).
pub(crate) fn failure(out: &Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{what} should fail:\n{err}");
    assert_eq!(
        out.status.code(),
        Some(1),
        "{what}: not a clean error:\n{err}"
    );
    assert!(!err.contains("panicked"), "{what} panicked:\n{err}");
    err
}

/// stderr of a run that must succeed.
pub(crate) fn success(out: &Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{what} failed:\n{err}");
    err
}

/// The sorted names in `dir`.
pub(crate) fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A small model of the default scene (16², R = 2) baked into `dir`, with its `--raw` T.
pub(crate) fn small_model(dir: &Path) -> (PathBuf, PathBuf) {
    let (m, t) = (dir.join("m.relight"), dir.join("t.npy"));
    let out = relight()
        .args([
            "bake", "default", "--res", "16", "--cube", "2", "-q", "--raw",
        ])
        .arg(&t)
        .arg("-o")
        .arg(&m)
        .output()
        .unwrap();
    success(&out, "the small bake");
    (m, t)
}
