//! Resumable compression (`compress::checkpoint`): a checkpoint reproduces the uninterrupted
//! model byte for byte for every method, traces only what was not saved, names and redoes
//! damaged files, and refuses saved work made from other inputs.

mod common;

use std::path::{Path, PathBuf};

use compress::{
    Checkpoint, CheckpointError, CompressError, CompressSettings, DenseSource, Fingerprint, Method,
    TransportSource, compress, compress_with_checkpoint,
};

/// A shadow edge and a lobe that turn across the image (locally low-dimensional), with the
/// corner pixels inactive.
fn scene(w: usize, h: usize, r: usize) -> DenseSource {
    let l = 6 * r * r;
    let mut t = vec![0.0f32; w * h * l];
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64 / w as f64 - 0.5, y as f64 / h as f64 - 0.5);
            for j in 0..l {
                let k = j as f64 + 0.5;
                let z = 1.0 - 2.0 * k / l as f64;
                let phi = k * 2.399_963;
                let d = [(1.0 - z * z).sqrt() * phi.cos(), z];
                let c = (u * d[0] + 0.8 * z + v * d[1]).max(0.0);
                let vis = if d[0] + 0.3 * d[1] > 0.6 * (3.0 * v).sin() + 0.8 * u {
                    0.15
                } else {
                    1.0
                };
                t[(y * w + x) * l + j] = ((0.6 * c + 0.4 * c.powi(30)) * vis) as f32;
            }
        }
    }
    let mask = (0..w * h).map(|p| p != 0 && p != w * h - 1).collect();
    DenseSource {
        width: w,
        height: h,
        lights: l,
        t,
        mask,
    }
}

/// The default sample (4096 rows) is every row here, so there is exactly one attempt.
fn settings(method: Method) -> CompressSettings {
    CompressSettings {
        method,
        tile: 8,
        ..Default::default()
    }
}

fn fp(scene: &str) -> Fingerprint {
    let mut f = Fingerprint::new();
    f.text("scene", scene);
    f
}

fn run(
    src: &dyn TransportSource,
    s: &CompressSettings,
    ck: &Checkpoint,
) -> Result<Vec<u8>, CompressError> {
    Ok(compress_with_checkpoint(src, s, &|_| {}, Some(ck))?
        .0
        .to_bytes())
}

/// Byte equality of two model files, reporting the first difference.
fn same(got: &[u8], want: &[u8], what: &str) {
    if got != want {
        let at = got.iter().zip(want).position(|(a, b)| a != b);
        panic!(
            "{what}: the model differs from the uninterrupted one ({} vs {} bytes, first \
             difference at byte {at:?})",
            got.len(),
            want.len()
        );
    }
}

/// Deletes every attempt directory (`s<rows>`) of the checkpoint `dir` but the first (the
/// smallest sample), after checking there are `attempts` of them; returns the first.
fn keep_only_first_attempt(dir: &Path, attempts: usize) -> PathBuf {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort_by_key(|p| {
        p.file_name().unwrap().to_string_lossy()[1..]
            .parse::<usize>()
            .unwrap()
    });
    assert_eq!(dirs.len(), attempts);
    for a in &dirs[1..] {
        std::fs::remove_dir_all(a).unwrap();
    }
    dirs.swap_remove(0)
}

fn tile_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().unwrap().to_string_lossy().starts_with('t') {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn reference(src: &DenseSource, s: &CompressSettings) -> Vec<u8> {
    compress(src, s, &|_| {}).unwrap().0.to_bytes()
}

#[test]
fn every_method_resumes_to_the_same_bytes_without_tracing_again() {
    let src = scene(24, 20, 3);
    for method in [
        Method::Adaptive,
        Method::Blocks(4),
        Method::Global,
        Method::Cpca(3),
        Method::CpcaAdaptive,
    ] {
        let s = settings(method);
        let want = reference(&src, &s);
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("m.relight.partial");
        let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
        assert!(!ck.resumed());
        same(
            &run(&src, &s, &ck).unwrap(),
            &want,
            &format!("{method}: with a checkpoint"),
        );
        let tiles = tile_files(&dir).len();
        // 24×20 in 8×8 tiles.
        assert_eq!(tiles, 9, "{method}");
        assert_eq!(ck.stats().written, tiles + 2, "{method}: basis, μ, tiles");

        let c = common::Counting::new(&src);
        let ck = Checkpoint::open(&dir, &c, &s, &fp("a"), true).unwrap();
        assert!(ck.resumed());
        same(
            &run(&c, &s, &ck).unwrap(),
            &want,
            &format!("{method}: resumed"),
        );
        assert_eq!(c.total(), 0, "{method}: traced again");
        let st = ck.stats();
        assert_eq!((st.basis_reused, st.mu_reused, st.tiles_reused), (1, 1, 9));
        assert!(st.damaged.is_empty() && st.write_error.is_none());
        ck.remove().unwrap();
        assert!(!dir.exists());
    }
}

#[test]
fn a_partial_checkpoint_traces_only_the_missing_tiles() {
    let src = scene(24, 20, 3);
    let s = settings(Method::Adaptive);
    let want = reference(&src, &s);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("p");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    run(&src, &s, &ck).unwrap();
    let files = tile_files(&dir);
    // Tiles 0 (missing its first pixel) and 4 (full 8×8) are lost, as if killed before.
    std::fs::remove_file(&files[0]).unwrap();
    std::fs::remove_file(&files[4]).unwrap();
    std::fs::remove_file(dir.join("s4096/mu.bin")).unwrap();
    let c = common::Counting::new(&src);
    let ck = Checkpoint::open(&dir, &c, &s, &fp("a"), true).unwrap();
    same(&run(&c, &s, &ck).unwrap(), &want, "resumed");
    let traced = c.total();
    let mu_rows = traced - (63 + 64);
    assert!(traced > 63 + 64, "the μ estimate traces its patches again");
    let st = ck.stats();
    assert_eq!((st.basis_reused, st.mu_reused, st.tiles_reused), (1, 0, 7));
    assert_eq!(st.written, 3, "μ and the two tiles are saved again");
    // Nothing but the two tiles and the μ patches (at most 4 centres × 8×8 nested) is traced.
    assert!(mu_rows <= 4 * 64, "{mu_rows} rows for μ");
}

#[test]
fn damaged_tile_files_are_named_and_recomputed() {
    let src = scene(24, 20, 3);
    let s = settings(Method::Adaptive);
    let want = reference(&src, &s);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("d");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    run(&src, &s, &ck).unwrap();
    let files = tile_files(&dir);
    let (flipped, cut, swapped) = (&files[2], &files[5], &files[7]);
    let mut b = std::fs::read(flipped).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0x10;
    std::fs::write(flipped, b).unwrap();
    let b = std::fs::read(cut).unwrap();
    std::fs::write(cut, &b[..b.len() - 9]).unwrap();
    // A whole, valid file for another tile: its rectangle gives it away.
    std::fs::copy(&files[8], swapped).unwrap();
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "resumed");
    let st = ck.stats();
    let mut damaged = st.damaged.clone();
    damaged.sort();
    assert_eq!(damaged, vec![flipped.clone(), cut.clone(), swapped.clone()]);
    assert_eq!(st.tiles_reused, 6);
    // The recomputed tiles were written again and now load.
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "resumed");
    assert_eq!((ck.stats().tiles_reused, ck.stats().damaged.len()), (9, 0));
}

#[test]
fn a_resume_with_other_inputs_is_refused_naming_the_input() {
    let src = scene(16, 16, 2);
    let s = settings(Method::Adaptive);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("x");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    run(&src, &s, &ck).unwrap();
    let what = |r: Result<Checkpoint, CheckpointError>| match r {
        Err(e @ CheckpointError::Mismatch { .. }) => {
            let CheckpointError::Mismatch { what, .. } = &e else {
                unreachable!()
            };
            assert!(e.to_string().contains(&dir.display().to_string()));
            what.clone()
        }
        other => panic!("expected a mismatch, got {other:?}"),
    };
    assert_eq!(
        what(Checkpoint::open(&dir, &src, &s, &fp("b"), true)),
        "scene"
    );
    let mut extra = fp("a");
    extra.bytes("texture", b"x");
    assert_eq!(
        what(Checkpoint::open(&dir, &src, &s, &extra, true)),
        "texture"
    );
    let other = CompressSettings {
        tolerance: 0.1,
        ..s.clone()
    };
    assert_eq!(
        what(Checkpoint::open(&dir, &src, &other, &fp("a"), true)),
        "compress settings"
    );
    let mut masked = src.clone();
    masked.mask[5] = false;
    assert_eq!(
        what(Checkpoint::open(&dir, &masked, &s, &fp("a"), true)),
        "transport"
    );
    // The refused resumes left the saved work alone.
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    assert!(ck.resumed());
    // A checkpoint opened for other settings is not used by mistake.
    assert!(matches!(
        compress_with_checkpoint(&src, &other, &|_| {}, Some(&ck)),
        Err(CompressError::Settings(_))
    ));
    std::fs::write(dir.join("manifest.json"), "{\"entries\": 3").unwrap();
    assert!(matches!(
        Checkpoint::open(&dir, &src, &s, &fp("a"), true),
        Err(CheckpointError::DamagedManifest { .. })
    ));
}

#[test]
fn starting_over_deletes_only_a_checkpoint() {
    let src = scene(16, 16, 2);
    let s = settings(Method::Adaptive);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("o");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    run(&src, &s, &ck).unwrap();
    assert!(!tile_files(&dir).is_empty());
    let ck = Checkpoint::open(&dir, &src, &s, &fp("b"), false).unwrap();
    assert!(ck.discarded_previous() && !ck.resumed());
    assert!(tile_files(&dir).is_empty());
    // Resuming where nothing was saved starts empty.
    let fresh = tmp.path().join("none");
    let ck = Checkpoint::open(&fresh, &src, &s, &fp("a"), true).unwrap();
    assert!(!ck.resumed() && !ck.discarded_previous());
    // A run killed before its manifest was renamed into place left only a temporary file.
    for resume in [false, true] {
        let killed = tmp.path().join(format!("killed-{resume}"));
        std::fs::create_dir(&killed).unwrap();
        std::fs::write(killed.join(".manifest.json.tmp123"), "{\"entr").unwrap();
        let ck = Checkpoint::open(&killed, &src, &s, &fp("a"), resume).unwrap();
        assert!(!ck.resumed());
        assert!(killed.join("manifest.json").exists());
    }
    // A directory of someone else's files is never deleted.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    for resume in [false, true] {
        assert!(matches!(
            Checkpoint::open(&foreign, &src, &s, &fp("a"), resume),
            Err(CheckpointError::NotACheckpoint { .. })
        ));
    }
    assert_eq!(std::fs::read(foreign.join("notes.txt")).unwrap(), b"mine");
}

#[test]
fn a_resume_after_sample_retries_matches() {
    // A sample of 24 rows misses most of this T, so the default energy retries with 48, 96…
    let src = scene(32, 32, 4);
    let s = CompressSettings {
        sample_rows: 24,
        tile: 16,
        ..Default::default()
    };
    let (m, r) = compress(&src, &s, &|_| {}).unwrap();
    assert!(r.sample_retries > 0, "the test needs a retry");
    let want = m.to_bytes();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("r");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "resumed");
    assert_eq!(ck.stats().basis_reused, 0);
    // Killed after the first attempt's basis was saved: every later file is lost, so the
    // resumed run loads the first basis and must fit the next one as an uninterrupted run
    // does (from a basis cache that has seen the first sample).
    let first = keep_only_first_attempt(&dir, r.sample_retries + 1);
    for e in std::fs::read_dir(&first).unwrap() {
        let p = e.unwrap().path();
        if !["basis.bin", "stop.bin"].contains(&p.file_name().unwrap().to_str().unwrap()) {
            if p.is_dir() {
                std::fs::remove_dir_all(p).unwrap();
            } else {
                std::fs::remove_file(p).unwrap();
            }
        }
    }
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "resumed");
    assert_eq!(ck.stats().basis_reused, 1);
}

#[test]
fn a_failed_save_stops_saving_but_not_the_run() {
    let src = scene(16, 16, 2);
    let s = settings(Method::Adaptive);
    let want = reference(&src, &s);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("w");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    // A file where the attempt's directory must go: every save fails.
    std::fs::write(dir.join("s4096"), "in the way").unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "with failing saves");
    let st = ck.stats();
    assert_eq!(st.written, 0);
    let e = st.write_error.expect("the failure is reported");
    assert!(e.contains("basis.bin"), "{e}");
}

#[test]
fn a_resume_from_a_sample_grown_for_n_stability_matches() {
    // At 64 rows (held out: a fifth) N moves by more than 10 % with the doubling, so the first
    // attempts are grown for N's stability; they are saved as that verdict alone, with no basis
    // (and no loss estimate), which a resume must not need.
    let src = scene(48, 48, 4);
    let s = CompressSettings {
        sample_rows: 64,
        tile: 16,
        ..Default::default()
    };
    let (m, r) = compress(&src, &s, &|_| {}).unwrap();
    let ns = &r.n_by_sample;
    assert!(
        ns.len() >= 2 && ns[0][0] >= 64 && ns[1][1].abs_diff(ns[0][1]) * 10 > ns[0][1],
        "the test needs a retry for N's stability: {ns:?}"
    );
    let want = m.to_bytes();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("n");
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), false).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "checkpointed");
    // Killed after the first attempt was saved: as it grew, only its verdict, not its basis.
    let first = keep_only_first_attempt(&dir, r.sample_retries + 1);
    let names: Vec<String> = std::fs::read_dir(&first)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["stop.bin"]);
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    same(&run(&src, &s, &ck).unwrap(), &want, "resumed");
    let st = ck.stats();
    assert_eq!(st.basis_reused, 1);
    assert!(st.damaged.is_empty(), "{:?}", st.damaged);
    // A damaged verdict is named and the attempt fitted again, to the same model.
    keep_only_first_attempt(&dir, r.sample_retries + 1);
    let stop = first.join("stop.bin");
    let mut b = std::fs::read(&stop).unwrap();
    let last = b.len() - 5;
    b[last] ^= 1;
    std::fs::write(&stop, b).unwrap();
    let ck = Checkpoint::open(&dir, &src, &s, &fp("a"), true).unwrap();
    same(
        &run(&src, &s, &ck).unwrap(),
        &want,
        "resumed past a damaged verdict",
    );
    let st = ck.stats();
    assert_eq!((st.basis_reused, st.damaged), (0, vec![stop]));
}
