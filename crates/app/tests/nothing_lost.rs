//! Nothing is lost: a full disk, a bad output path, a settings typo or a second bake of the same
//! output fails loudly before it can destroy a file, a checkpoint or another bake's work, and
//! leaves no stale file behind.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{failure, listing, relight, run, run_with_file_limit, small_model, success};

/// A PNG written past the file-size limit (a full disk) fails, names the file, keeps the old
/// image byte for byte and leaves no temporary file; so does `--raw`'s `.npy`.
#[test]
fn a_full_disk_fails_loudly_and_keeps_the_old_file() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.relight");
    let m = model.to_str().unwrap();
    success(
        &run(&[
            "bake", "default", "--res", "64", "--cube", "2", "-q", "-o", m,
        ]),
        "the bake",
    );
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let keep = out.join("keep.png");
    let old = vec![7u8; 4000];
    std::fs::write(&keep, &old).unwrap();
    // 1 KiB: the 64² PNG needs more.
    let r = run_with_file_limit(1, &["render", m, "--cpu", "-o", keep.to_str().unwrap()]);
    let err = failure(&r, "render onto a full disk");
    assert!(
        err.contains("keep.png") && err.contains("File too large"),
        "{err}"
    );
    assert!(!err.contains("wrote"), "{err}");
    assert_eq!(std::fs::read(&keep).unwrap(), old);
    assert_eq!(listing(&out), ["keep.png"]);

    let exr = out.join("keep.exr");
    let r = run_with_file_limit(1, &["render", m, "--cpu", "-o", exr.to_str().unwrap()]);
    failure(&r, "an EXR onto a full disk");
    assert_eq!(listing(&out), ["keep.png"]);

    // --raw on a full disk: the error names the file, and no T.npy.partial is left.
    let t = out.join("T.npy");
    let o = out.join("v.relight");
    let r = run_with_file_limit(
        64,
        &[
            "bake",
            "default",
            "--res",
            "32",
            "--cube",
            "4",
            "-q",
            "--raw",
            t.to_str().unwrap(),
            "-o",
            o.to_str().unwrap(),
        ],
    );
    let err = failure(&r, "--raw onto a full disk");
    assert!(
        err.contains("T.npy") && err.contains("File too large"),
        "{err}"
    );
    assert_eq!(listing(&out), ["keep.png"]);
}

/// A bake whose checkpoint cannot be written (a full disk) leaves no empty `OUT.partial/`, no
/// lock and no temporary file.
#[test]
fn a_bake_on_a_full_disk_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    // Room for the lock file's PID, not for the checkpoint's manifest.
    let r = run_with_file_limit(
        0,
        &[
            "bake",
            "default",
            "--res",
            "16",
            "--cube",
            "2",
            "-q",
            "-o",
            o.to_str().unwrap(),
        ],
    );
    failure(&r, "a bake onto a full disk");
    assert!(listing(dir.path()).is_empty(), "{:?}", listing(dir.path()));
}

/// `-o` (and the viewer's `--screenshot` and `--stats-json`) that is the input, a folder, a
/// device, or in a folder that does not exist (or is a file) is refused before any work: the
/// input is untouched and nothing is created.
#[test]
fn bad_output_paths_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let (model, raw) = small_model(dir.path());
    let before = std::fs::read(&model).unwrap();
    let m = model.to_str().unwrap();
    let d = dir.path().to_str().unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["bake".into(), m.into(), "-o".into(), m.into()],
            "is the scene",
        ),
        (
            vec![
                "render".into(),
                m.into(),
                "--cpu".into(),
                "-o".into(),
                m.into(),
            ],
            "must end in",
        ),
        (
            vec![
                "bake".into(),
                "default".into(),
                "-o".into(),
                dir.path().display().to_string(),
            ],
            "is a folder",
        ),
        (
            vec![
                "bake".into(),
                "default".into(),
                "-o".into(),
                format!("{m}/x.relight"),
            ],
            "not a folder",
        ),
        (
            vec![
                "bake".into(),
                "default".into(),
                "-o".into(),
                "/dev/null".into(),
            ],
            "not a regular file",
        ),
        (
            vec![
                "bake".into(),
                "default".into(),
                "-o".into(),
                dir.path().join("no/such/x.relight").display().to_string(),
            ],
            "folder",
        ),
        (
            vec![
                "render".into(),
                m.into(),
                "--cpu".into(),
                "--reference".into(),
                raw.display().to_string(),
                "-o".into(),
                dir.path().display().to_string() + "/",
            ],
            "must end in",
        ),
        (
            vec![
                "bake".into(),
                "default".into(),
                "--raw".into(),
                raw.display().to_string(),
                "-o".into(),
                raw.display().to_string(),
            ],
            "same file",
        ),
    ];
    for (args, expected) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let t = Instant::now();
        let err = failure(&run(&args), &format!("{args:?}"));
        assert!(err.contains(expected), "{args:?}: {err}");
        assert!(!err.contains("effect plan"), "work started: {err}");
        assert!(t.elapsed() < Duration::from_secs(20));
    }
    // The viewer's scripted run checks its outputs before a window opens (none can here).
    let shot = dir.path().join("shot.png");
    let s = shot.to_str().unwrap();
    let jpg = dir.path().join("shot.jpg");
    for (args, expected) in [
        (vec!["view", m, "--screenshot", m], "is the input"),
        (vec!["view", m, "--screenshot", d], "is a folder"),
        (
            vec!["view", m, "--screenshot", jpg.to_str().unwrap()],
            "must end in .png or .ppm",
        ),
        (
            vec!["view", m, "--screenshot", s, "--stats-json", m],
            "is the input",
        ),
        (
            vec!["view", m, "--screenshot", s, "--stats-json", s],
            "same file",
        ),
    ] {
        let err = failure(&run(&args), &format!("{args:?}"));
        assert!(err.contains(expected), "{args:?}: {err}");
    }
    // A model with an .exr name rendered onto itself.
    let exr_model = dir.path().join("m.exr");
    std::fs::copy(&model, &exr_model).unwrap();
    let e = exr_model.to_str().unwrap();
    let err = failure(
        &run(&["render", e, "--cpu", "-o", e]),
        "render m.exr -o m.exr",
    );
    assert!(err.contains("is the model"), "{err}");
    assert_eq!(std::fs::read(&exr_model).unwrap(), before);
    assert_eq!(std::fs::read(&model).unwrap(), before);
    assert_eq!(listing(dir.path()), ["m.exr", "m.relight", "t.npy"]);
}

/// A settings typo is refused, naming the flag, before `OUT.partial/` is touched: the saved
/// work is still there, byte for byte, for the corrected `--resume`.
#[test]
fn a_settings_typo_leaves_the_checkpoint_alone() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    let partial = dir.path().join("v.relight.partial");
    std::fs::create_dir_all(partial.join("s4096")).unwrap();
    std::fs::write(partial.join("manifest.json"), b"{\"entries\": {}}").unwrap();
    std::fs::write(partial.join("s4096/basis.bin"), b"saved work").unwrap();
    let typos: &[(&[&str], &str)] = &[
        (&["--tolerance", "2"], "--tolerance"),
        (&["--tolerance", "nan"], "--tolerance"),
        (&["--energy", "0"], "--energy"),
        (&["--energy", "1.5"], "--energy"),
        (&["--n-stable", "-1"], "--n-stable"),
        (&["--n-stable", "nan"], "--n-stable"),
        (&["--sample-rows", "0"], "--sample-rows"),
        (&["--tile", "0"], "--tile"),
        (&["--method", "blocks:0"], "--method"),
        (&["--method", "pca"], "--method"),
        (&["--res", "abc"], "--res"),
        (&["--res", "0"], "--res"),
        (&["--cube", "0"], "--cube"),
        (&["--cube", "4294967296"], "--cube"),
        (&["--texel-samples", "0"], "--texel-samples"),
        (&["--camera-samples", "100000"], "--camera-samples"),
        (&["--shadows", "maybe"], "--shadows"),
        (&["--bounces", "3"], "--bounces"),
        (&["--fov", "0"], "--fov"),
        (&["--up", "0,0,0"], "--up"),
        (&["--eye", "1,2,3", "--target", "1,2,3"], "--eye"),
    ];
    for (typo, flag) in typos {
        let mut args = vec!["bake", "default", "--res", "32", "--cube", "4", "-o"];
        args.push(o.to_str().unwrap());
        // A later --res replaces the first one.
        args.extend_from_slice(typo);
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{typo:?} was accepted");
        assert!(!err.contains("panicked"), "{typo:?}: {err}");
        assert!(err.contains(flag), "{typo:?} does not name {flag}: {err}");
        assert_eq!(listing(&partial), ["manifest.json", "s4096"], "{typo:?}");
        assert_eq!(
            std::fs::read(partial.join("s4096/basis.bin")).unwrap(),
            b"saved work"
        );
        assert_eq!(listing(dir.path()), ["v.relight.partial"], "{typo:?}");
    }
}

/// Two bakes of one output: while the first holds `OUT.lock` the second is refused and names
/// the first's PID; the first then finishes. A lock left by a killed bake is taken over.
#[test]
fn two_bakes_of_one_output_are_locked_against_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    let lock = dir.path().join("v.relight.lock");
    let args = ["bake", "default", "--res", "48", "--cube", "6", "-q", "-o"];
    let first = relight()
        .args(args)
        .arg(&o)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = first.id().to_string();
    let t = Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |s| s.trim() != pid) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the first bake took no lock"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // Stopped while it holds the lock, so that the second bake surely meets it.
    assert!(
        std::process::Command::new("kill")
            .args(["-STOP", &pid])
            .status()
            .unwrap()
            .success()
    );
    let second = relight().args(args).arg(&o).output().unwrap();
    assert!(
        std::process::Command::new("kill")
            .args(["-CONT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let err = failure(&second, "the second bake");
    assert!(err.contains("another bake") && err.contains(&pid), "{err}");
    let first = first.wait_with_output().unwrap();
    success(&first, "the first bake");
    assert_eq!(listing(dir.path()), ["v.relight"]);

    // A bake killed outright leaves its lock file; the next bake takes it over.
    let mut killed = relight()
        .args(args)
        .arg(&o)
        .args(["--tolerance", "0.01"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let dead = killed.id().to_string();
    let t = Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |s| s.trim() != dead) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the bake took no lock"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    killed.kill().unwrap();
    killed.wait().unwrap();
    assert_eq!(std::fs::read_to_string(&lock).unwrap().trim(), dead);
    let next = relight().args(args).arg(&o).output().unwrap();
    let err = success(&next, "the bake after a killed one");
    assert!(
        err.contains("taking over the lock") && err.contains(&dead),
        "{err}"
    );
    assert!(!lock.exists());
}

/// A temporary file left by a process killed while writing the model (`.OUT.tmpPID`) is removed
/// by the next write into that folder.
#[test]
fn stale_temporary_files_of_dead_processes_are_removed() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    // A PID above the kernel's limit never runs.
    let stale = dir.path().join(".v.relight.tmp4194999");
    std::fs::write(&stale, b"half a model").unwrap();
    let other = dir.path().join(".unrelated.tmp");
    std::fs::write(&other, b"not ours").unwrap();
    success(
        &run(&[
            "bake",
            "default",
            "--res",
            "16",
            "--cube",
            "2",
            "-q",
            "-o",
            o.to_str().unwrap(),
        ]),
        "a bake beside a stale temporary file",
    );
    assert_eq!(listing(dir.path()), [".unrelated.tmp", "v.relight"]);
}

/// `analyze` with an environment that does not exist fails before it creates its output
/// folder.
#[test]
fn a_failed_analyze_leaves_no_empty_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = small_model(dir.path());
    let report = dir.path().join("report");
    let out = run(&[
        "analyze",
        model.to_str().unwrap(),
        "--quick",
        "-q",
        "--envs",
        dir.path().join("missing.hdr").to_str().unwrap(),
        "-o",
        report.to_str().unwrap(),
    ]);
    let err = failure(&out, "analyze with a missing environment");
    assert!(err.contains("missing.hdr"), "{err}");
    assert!(!report.exists());
    assert!(!Path::new(&report).exists());
}

/// A bake admitted because its least need fits, whose global basis turns out large, is held
/// to the memory limit: it stops with a message naming the limit and where its finished work
/// is, removes its lock, and leaves the previous model alone.
#[cfg(target_os = "linux")]
#[test]
fn a_bake_over_its_memory_limit_stops_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("v.relight");
    std::fs::write(&o, b"the previous model").unwrap();
    // At ε = 10⁻⁴ the 64², R = 16 bake keeps N ≈ 860 of 1536 and peaks near 350 MB; it needs at
    // least 0.10 GiB with two threads.
    let out = relight()
        .args([
            "bake",
            "default",
            "--method",
            "adaptive",
            "--res",
            "64",
            "--cube",
            "16",
            "--tolerance",
            "0.0001",
            "-o",
        ])
        .arg(&o)
        .env("RELIGHT_MEMORY_LIMIT", "150M")
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .unwrap();
    let err = failure(&out, "a bake over its memory limit");
    assert!(err.contains("held to that"), "{err}");
    assert!(
        err.contains("reached its memory limit of 0.15 GiB"),
        "{err}"
    );
    assert!(err.contains("v.relight.partial"), "{err}");
    assert_eq!(std::fs::read(&o).unwrap(), b"the previous model");
    assert!(!dir.path().join("v.relight.lock").exists());
}
