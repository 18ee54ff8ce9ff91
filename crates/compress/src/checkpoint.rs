//! Resumable compression: a directory of finished work that a killed run picks up again.
//!
//! The expensive part of a bake is tracing rows, which happens inside [`crate::compress`]: the
//! global basis sample, the μ estimate and every tile. A [`Checkpoint`] keeps, beside the
//! output, each of these results once it is complete, with exact f64/f32 bits, so a resumed run
//! ([`crate::compress_with_checkpoint`]) skips them and produces the same model bit for bit
//! (every result is a deterministic function of the inputs, on any number of threads: tile
//! results do not depend on thread scheduling, sums are reduced in tile order, and faer splits
//! its work into a fixed number of tasks, [`crate::linalg::FAER_TASKS`]).
//!
//! Layout of the directory:
//!
//! ```text
//! manifest.json                     what the work was made from (Fingerprint + compress inputs)
//! s{rows}/basis.bin                 the global basis fitted to a sample of {rows} rows
//! s{rows}/stop.bin                  or, where that sample grew, only why (N moved, no budget)
//! s{rows}/mu.bin                    the §5.1 μ estimate
//! s{rows}/leaves-{τ}-{τkeep}/t{i}.bin  tile i of a streamed pass (leaves, sums, quadtree stats)
//! s{rows}/projected/t{i}.bin        tile i projected (`X = T V_g`), for the clustering methods
//! ```
//!
//! `{rows}` separates the retries with a larger sample and `{τ}` (hex f64 bits) the second
//! pass with the exact budget. Every file is written to a temporary name and renamed, so a kill
//! leaves either the whole file or none; each carries a magic, its kind, its length and a CRC32.
//! A damaged file (truncated, bit-flipped, wrong shape) is not an error: its result is
//! recomputed and the file is named in [`CheckpointStats::damaged`]. A manifest that disagrees
//! with the inputs of a resumed run is an error ([`CheckpointError::Mismatch`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use faer::Mat;

use crate::basis::GlobalBasis;
use crate::leaf::Leaf;
use crate::params::MuEstimate;
use crate::pipeline::{Stop, Sums};
use crate::rows::{Rect, TileData};
use crate::tree::TreeStats;
use crate::{CompressSettings, TransportSource};

/// Version of the checkpoint files; a resume refuses other versions through the manifest.
const FORMAT: u32 = 3;
const MAGIC: [u8; 8] = *b"RLCKPT\0\x01";
const MANIFEST: &str = "manifest.json";

const KIND_BASIS: u32 = 1;
const KIND_MU: u32 = 2;
const KIND_LEAVES: u32 = 3;
const KIND_PROJECTED: u32 = 4;
const KIND_STOP: u32 = 5;

/// Errors opening or removing a checkpoint directory (saving and loading inside a run never
/// fail the run: see [`CheckpointStats`]).
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading, writing or removing a file of the checkpoint failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The i/o error.
        #[source]
        source: std::io::Error,
    },
    /// The saved work was made from other inputs, so it cannot be resumed.
    #[error(
        "the partial work in {dir} does not match this run in \"{what}\" (saved: {saved}; now: \
         {now}); start over instead of resuming"
    )]
    Mismatch {
        /// The checkpoint directory.
        dir: PathBuf,
        /// Which input differs (a [`Fingerprint`] entry name).
        what: String,
        /// Its value in the saved manifest.
        saved: String,
        /// Its value now.
        now: String,
    },
    /// The manifest cannot be read as one.
    #[error("checkpoint manifest {path} is damaged: {why}")]
    DamagedManifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// The directory exists but holds no checkpoint manifest, so it is not removed.
    #[error(
        "{dir} exists but is not a relight checkpoint (no {MANIFEST}); remove it or choose \
         another output"
    )]
    NotACheckpoint {
        /// The directory.
        dir: PathBuf,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Named descriptions of what a checkpoint is made from; a resume must match every entry.
///
/// The caller describes its inputs (scene, bake settings); [`Checkpoint::open`] adds the
/// compression settings, the source's shape and its active-pixel mask.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Fingerprint {
    entries: BTreeMap<String, String>,
}

impl Fingerprint {
    /// An empty fingerprint.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records `value` verbatim under `name` (short values: settings, paths).
    pub fn text(&mut self, name: &str, value: impl Into<String>) -> &mut Self {
        self.entries.insert(name.to_string(), value.into());
        self
    }

    /// Records a 64-bit FNV-1a hash and the length of `data` under `name` (file contents,
    /// buffers).
    pub fn bytes(&mut self, name: &str, data: &[u8]) -> &mut Self {
        self.text(
            name,
            format!("fnv1a64 {:016x}, {} bytes", fnv1a(data), data.len()),
        )
    }

    /// The entries, by name.
    pub fn entries(&self) -> &BTreeMap<String, String> {
        &self.entries
    }
}

fn fnv1a(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// What a checkpoint saved and reused during a run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CheckpointStats {
    /// Attempts (one per sample size tried) whose global basis, or for an attempt whose
    /// sample grew its verdict, was loaded instead of fitted.
    pub basis_reused: usize,
    /// μ estimates loaded instead of measured.
    pub mu_reused: usize,
    /// Tiles loaded instead of traced and factored.
    pub tiles_reused: usize,
    /// Results written (bases, μ estimates, tiles).
    pub written: usize,
    /// Damaged files found and recomputed (their results were recomputed and rewritten).
    pub damaged: Vec<PathBuf>,
    /// The first write that failed; after it nothing more is saved and the run goes on.
    pub write_error: Option<String>,
}

/// A checkpoint directory for one compression (see the module documentation).
#[derive(Debug)]
pub struct Checkpoint {
    dir: PathBuf,
    /// `format!("{settings:?}")` of the settings it was opened for.
    settings: String,
    /// The source's shape and mask entry.
    source: String,
    resumed: bool,
    discarded: bool,
    stats: Mutex<CheckpointStats>,
    disabled: AtomicBool,
    /// Sample sizes whose basis was loaded, so the run's basis cache has not seen them yet.
    replay: Mutex<Vec<usize>>,
}

impl Checkpoint {
    /// Opens the checkpoint directory `dir` for compressing `source` with `settings`.
    ///
    /// With `resume`, saved work in `dir` is reused when its manifest matches `inputs`, the
    /// settings and the source (else [`CheckpointError::Mismatch`]); a missing `dir` starts
    /// empty ([`Checkpoint::resumed`] is then false). Without `resume`, an earlier checkpoint
    /// in `dir` is deleted ([`Checkpoint::discarded_previous`]). A `dir` that exists without a
    /// manifest is never deleted ([`CheckpointError::NotACheckpoint`]).
    pub fn open(
        dir: &Path,
        source: &dyn TransportSource,
        settings: &CompressSettings,
        inputs: &Fingerprint,
        resume: bool,
    ) -> Result<Checkpoint, CheckpointError> {
        let mut fp = inputs.clone();
        let settings_key = format!("{settings:?}");
        let source_key = source_key(source);
        fp.text("checkpoint format", FORMAT.to_string())
            .text("compress settings", settings_key.clone())
            .text("transport", source_key.clone());
        let manifest = dir.join(MANIFEST);
        let exists = dir.exists();
        if exists && !manifest.exists() && !is_empty_dir(dir) {
            return Err(CheckpointError::NotACheckpoint {
                dir: dir.to_path_buf(),
            });
        }
        let mut resumed = false;
        let mut discarded = false;
        if exists && manifest.exists() {
            if resume {
                check_manifest(dir, &manifest, &fp)?;
                resumed = true;
            } else {
                std::fs::remove_dir_all(dir).map_err(io_err(dir))?;
                discarded = true;
            }
        }
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        if !resumed {
            let json = serde_json::json!({ "entries": fp.entries });
            let text = serde_json::to_string_pretty(&json).unwrap_or_default();
            write_atomic(&manifest, text.as_bytes()).map_err(io_err(&manifest))?;
        }
        Ok(Checkpoint {
            dir: dir.to_path_buf(),
            settings: settings_key,
            source: source_key,
            resumed,
            discarded,
            stats: Mutex::new(CheckpointStats::default()),
            disabled: AtomicBool::new(false),
            replay: Mutex::new(Vec::new()),
        })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether saved work was found and is being reused.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// Whether an earlier checkpoint was deleted because this run does not resume.
    pub fn discarded_previous(&self) -> bool {
        self.discarded
    }

    /// What was saved and reused so far.
    pub fn stats(&self) -> CheckpointStats {
        self.lock().clone()
    }

    /// Deletes the directory (after the model it was for has been written).
    pub fn remove(self) -> Result<(), CheckpointError> {
        std::fs::remove_dir_all(&self.dir).map_err(io_err(&self.dir))
    }

    /// Whether this checkpoint was opened for `settings` and `source`.
    pub(crate) fn matches(
        &self,
        source: &dyn TransportSource,
        settings: &CompressSettings,
    ) -> bool {
        self.settings == format!("{settings:?}") && self.source == source_key(source)
    }

    /// The store of one attempt, whose global basis is fitted to `sample_rows` rows.
    pub(crate) fn attempt(&self, sample_rows: usize) -> Attempt<'_> {
        Attempt {
            ck: self,
            dir: self.dir.join(format!("s{sample_rows}")),
            sample_rows,
        }
    }

    /// The sample sizes of loaded bases since the last call, in order: a fit that follows them
    /// must first replay them on its basis cache, to start from the state an uninterrupted run
    /// would have.
    pub(crate) fn take_replays(&self) -> Vec<usize> {
        std::mem::take(&mut *self.replay.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, CheckpointStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Reads and checks one file; `None` when it is missing or damaged (then recorded).
    fn load<T>(
        &self,
        path: &Path,
        kind: u32,
        decode: impl FnOnce(&mut Dec<'_>) -> Result<T, String>,
    ) -> Option<T> {
        let bytes = std::fs::read(path).ok()?;
        match open_payload(&bytes, kind).and_then(|p| {
            let mut d = Dec { buf: p, pos: 0 };
            let v = decode(&mut d)?;
            if d.pos != p.len() {
                return Err(format!("{} bytes left over", p.len() - d.pos));
            }
            Ok(v)
        }) {
            Ok(v) => Some(v),
            Err(_) => {
                self.lock().damaged.push(path.to_path_buf());
                None
            }
        }
    }

    /// Writes one file atomically; the first failure turns saving off.
    fn save(&self, path: &Path, kind: u32, payload: Enc) {
        if self.disabled.load(Ordering::Relaxed) {
            return;
        }
        let bytes = seal(kind, payload.0);
        let result = path
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|()| write_atomic(path, &bytes));
        let mut s = self.lock();
        match result {
            Ok(()) => s.written += 1,
            Err(e) => {
                self.disabled.store(true, Ordering::Relaxed);
                s.write_error
                    .get_or_insert_with(|| format!("{}: {e}", path.display()));
            }
        }
    }
}

fn source_key(source: &dyn TransportSource) -> String {
    let (w, h) = (source.width(), source.height());
    let mask: Vec<u8> = (0..w * h).map(|p| u8::from(source.active(p))).collect();
    format!(
        "{w}×{h} pixels, {} lights, mask fnv1a64 {:016x}",
        source.lights(),
        fnv1a(&mask)
    )
}

/// Whether `dir` holds nothing but temporary files of [`write_atomic`] (a run killed before
/// its manifest was renamed into place).
fn is_empty_dir(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten().all(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with('.') && name.contains(".tmp") && e.path().is_file()
        })
    })
}

fn check_manifest(dir: &Path, manifest: &Path, fp: &Fingerprint) -> Result<(), CheckpointError> {
    let damaged = |why: String| CheckpointError::DamagedManifest {
        path: manifest.to_path_buf(),
        why,
    };
    let text = std::fs::read_to_string(manifest).map_err(io_err(manifest))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| damaged(e.to_string()))?;
    let saved = json
        .get("entries")
        .and_then(|e| e.as_object())
        .ok_or_else(|| damaged("no \"entries\" object".into()))?;
    let mut names: Vec<&String> = fp.entries.keys().chain(saved.keys()).collect();
    names.sort();
    names.dedup();
    for name in names {
        let old = saved.get(name.as_str()).map(|v| match v.as_str() {
            Some(s) => s.to_string(),
            None => v.to_string(),
        });
        let new = fp.entries.get(name.as_str()).cloned();
        if old != new {
            return Err(CheckpointError::Mismatch {
                dir: dir.to_path_buf(),
                what: name.clone(),
                saved: old.unwrap_or_else(|| "(none)".into()),
                now: new.unwrap_or_else(|| "(none)".into()),
            });
        }
    }
    Ok(())
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    Ok(crate::atomic::write_bytes(path, bytes)?)
}

/// Magic, kind, reserved word, payload length, payload, then a CRC32 of all that.
fn seal(kind: u32, payload: Vec<u8>) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 28);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fn open_payload(bytes: &[u8], kind: u32) -> Result<&[u8], String> {
    if bytes.len() < 28 {
        return Err(format!("{} bytes: shorter than a header", bytes.len()));
    }
    if bytes[..8] != MAGIC {
        return Err("bad magic".into());
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if crc32fast::hash(body) != crc {
        return Err("checksum mismatch".into());
    }
    let word = |at: usize| u32::from_le_bytes([body[at], body[at + 1], body[at + 2], body[at + 3]]);
    if word(8) != kind {
        return Err(format!("kind {} where {kind} was expected", word(8)));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&body[16..24]);
    if u64::from_le_bytes(len) != (body.len() - 24) as u64 {
        return Err("payload length does not match the file".into());
    }
    Ok(&body[24..])
}

/// Little-endian encoder.
#[derive(Default)]
struct Enc(Vec<u8>);

impl Enc {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn opt_f64(&mut self, v: Option<f64>) {
        self.u32(u32::from(v.is_some()));
        self.f64(v.unwrap_or(0.0));
    }
    fn u32s(&mut self, v: &[u32]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.u32(x));
    }
    fn f32s(&mut self, v: &[f32]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.u32(x.to_bits()));
    }
    fn f64s(&mut self, v: &[f64]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.f64(x));
    }
    fn rect(&mut self, r: Rect) {
        [r.x0, r.y0, r.w, r.h].iter().for_each(|&x| self.u32(x));
    }
    /// A matrix of f32 values held in f64 (debug builds check that none is rounded).
    fn mat32(&mut self, m: &Mat<f64>) {
        self.usize(m.nrows());
        self.usize(m.ncols());
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                let x = m[(i, j)];
                debug_assert_eq!(x as f32 as f64, x, "an entry is not an f32 value");
                self.u32((x as f32).to_bits());
            }
        }
    }
    fn history(&mut self, h: &[[usize; 2]]) {
        self.usize(h.len());
        for &[a, b] in h {
            self.usize(a);
            self.usize(b);
        }
    }
    fn mat(&mut self, m: faer::MatRef<'_, f64>) {
        self.usize(m.nrows());
        self.usize(m.ncols());
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                self.f64(m[(i, j)]);
            }
        }
    }
}

/// Bounds-checked little-endian decoder.
struct Dec<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Dec<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| format!("truncated at byte {}", self.pos))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(a))
    }
    fn usize(&mut self) -> Result<usize, String> {
        usize::try_from(self.u64()?).map_err(|e| e.to_string())
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn opt_f64(&mut self) -> Result<Option<f64>, String> {
        let some = self.u32()?;
        let v = self.f64()?;
        Ok((some != 0).then_some(v))
    }
    /// A length that `elem`-byte elements must fit in the remaining bytes.
    fn len(&mut self, elem: usize) -> Result<usize, String> {
        let n = self.usize()?;
        if n.saturating_mul(elem) > self.buf.len() - self.pos {
            return Err(format!("length {n} at byte {} exceeds the file", self.pos));
        }
        Ok(n)
    }
    fn u32s(&mut self) -> Result<Vec<u32>, String> {
        let n = self.len(4)?;
        (0..n).map(|_| self.u32()).collect()
    }
    fn f32s(&mut self) -> Result<Vec<f32>, String> {
        let n = self.len(4)?;
        (0..n).map(|_| self.u32().map(f32::from_bits)).collect()
    }
    fn f64s(&mut self) -> Result<Vec<f64>, String> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    fn rect(&mut self) -> Result<Rect, String> {
        Ok(Rect {
            x0: self.u32()?,
            y0: self.u32()?,
            w: self.u32()?,
            h: self.u32()?,
        })
    }
    /// A matrix's shape, checked to fit the remaining bytes at `elem` bytes per entry.
    fn shape(&mut self, elem: usize) -> Result<(usize, usize, usize), String> {
        let r = self.usize()?;
        let c = self.usize()?;
        let n = r.checked_mul(c).ok_or("matrix size overflows")?;
        if n.saturating_mul(elem) > self.buf.len() - self.pos {
            return Err(format!("{r}×{c} matrix exceeds the file"));
        }
        Ok((r, c, n))
    }
    fn mat32(&mut self) -> Result<Mat<f64>, String> {
        let (r, c, n) = self.shape(4)?;
        let data: Vec<f32> = (0..n)
            .map(|_| self.u32().map(f32::from_bits))
            .collect::<Result<_, _>>()?;
        Ok(Mat::from_fn(r, c, |i, j| data[j * r + i] as f64))
    }
    fn history(&mut self) -> Result<Vec<[usize; 2]>, String> {
        let k = self.len(16)?;
        (0..k).map(|_| Ok([self.usize()?, self.usize()?])).collect()
    }
    fn mat(&mut self) -> Result<Mat<f64>, String> {
        let (r, c, n) = self.shape(8)?;
        let data: Vec<f64> = (0..n).map(|_| self.f64()).collect::<Result<_, _>>()?;
        Ok(Mat::from_fn(r, c, |i, j| data[j * r + i]))
    }
}

fn ensure(ok: bool, what: &str) -> Result<(), String> {
    if ok { Ok(()) } else { Err(what.to_string()) }
}

/// The saved results of one attempt (one sample size).
pub(crate) struct Attempt<'a> {
    ck: &'a Checkpoint,
    dir: PathBuf,
    sample_rows: usize,
}

impl<'a> Attempt<'a> {
    /// The saved basis, or `None` (fit it again) where there is none or it is damaged.
    pub(crate) fn load_basis(&self, lights: usize) -> Option<GlobalBasis> {
        let path = self.dir.join("basis.bin");
        let b = self.ck.load(&path, KIND_BASIS, |d| {
            let v = d.mat32()?;
            let gram = crate::basis::BasisGram::new(d.mat()?);
            let sample = d.u32s()?;
            let norm2_est = d.f64()?;
            let loss2_est = d.f64()?;
            let n_by_sample = d.history()?;
            let held_out = d.u32()? != 0;
            let n = v.ncols();
            ensure(v.nrows() == lights && n > 0, "basis shape")?;
            ensure(gram.g.nrows() == n && gram.g.ncols() == n, "Gram shape")?;
            ensure(!loss2_est.is_nan(), "no loss estimate")?;
            let (support, v_support) = GlobalBasis::support_of(v.as_ref());
            Ok(GlobalBasis {
                v,
                gram,
                sample,
                norm2_est,
                loss2_est,
                n_by_sample,
                held_out,
                support,
                v_support,
            })
        })?;
        self.reused();
        Some(b)
    }

    /// Saves the basis of an attempt that goes on to the pass over the tiles. `V` is stored
    /// in f32, losslessly: its entries are the f32 values the model stores.
    pub(crate) fn save_basis(&self, b: &GlobalBasis) {
        let GlobalBasis {
            v,
            gram,
            sample,
            norm2_est,
            loss2_est,
            n_by_sample,
            held_out,
            support: _,
            v_support: _,
        } = b;
        let mut e = Enc::default();
        e.mat32(v);
        e.mat(gram.g.as_ref());
        e.u32s(sample);
        e.f64(*norm2_est);
        e.f64(*loss2_est);
        e.history(n_by_sample);
        e.u32(u32::from(*held_out));
        self.ck.save(&self.dir.join("basis.bin"), KIND_BASIS, e);
    }

    /// The saved verdict of an attempt that stopped before the pass, or `None`.
    pub(crate) fn load_stop(&self) -> Option<Stop> {
        let path = self.dir.join("stop.bin");
        let stop = self.ck.load(&path, KIND_STOP, |d| match d.u32()? {
            0 => Ok(Stop::Grow),
            1 => {
                let loss2 = d.f64()?;
                let norm2 = d.f64()?;
                ensure(loss2.is_finite() && norm2.is_finite(), "non-finite loss")?;
                Ok(Stop::NoBudget { loss2, norm2 })
            }
            k => Err(format!("unknown verdict {k}")),
        })?;
        self.reused();
        Some(stop)
    }

    /// Saves why this attempt stopped before the pass (its basis is not needed again).
    pub(crate) fn save_stop(&self, stop: Stop) {
        let mut e = Enc::default();
        match stop {
            Stop::Grow => e.u32(0),
            Stop::NoBudget { loss2, norm2 } => {
                e.u32(1);
                e.f64(loss2);
                e.f64(norm2);
            }
        }
        self.ck.save(&self.dir.join("stop.bin"), KIND_STOP, e);
    }

    /// Counts a loaded attempt, whose sample the run's basis cache has then not seen.
    fn reused(&self) {
        self.ck.lock().basis_reused += 1;
        self.ck
            .replay
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(self.sample_rows);
    }

    pub(crate) fn load_mu(&self) -> Option<MuEstimate> {
        let path = self.dir.join("mu.bin");
        let m = self.ck.load(&path, KIND_MU, |d| {
            let centres = d.u32s()?;
            let k = d.len(8)?;
            let points = (0..k)
                .map(|_| {
                    let m = d.len(16)?;
                    (0..m)
                        .map(|_| Ok((d.usize()?, d.usize()?)))
                        .collect::<Result<Vec<_>, String>>()
                })
                .collect::<Result<Vec<_>, String>>()?;
            let slope = d.opt_f64()?;
            let mu = d.opt_f64()?;
            let mu_binary = d.opt_f64()?;
            let p_star = d.opt_f64()?;
            let p_star_binary = d.opt_f64()?;
            let has = d.u32()? != 0;
            let c = d.usize()?;
            let p_opt = d.opt_f64()?;
            Ok(MuEstimate {
                centres,
                points,
                slope,
                mu,
                mu_binary,
                p_star,
                p_star_binary,
                predicted_clusters: has.then_some(c),
                p_opt,
            })
        })?;
        self.ck.lock().mu_reused += 1;
        Some(m)
    }

    pub(crate) fn save_mu(&self, m: &MuEstimate) {
        let MuEstimate {
            centres,
            points,
            slope,
            mu,
            mu_binary,
            p_star,
            p_star_binary,
            predicted_clusters,
            p_opt,
        } = m;
        let mut e = Enc::default();
        e.u32s(centres);
        e.usize(points.len());
        for row in points {
            e.usize(row.len());
            for &(p, n) in row {
                e.usize(p);
                e.usize(n);
            }
        }
        for v in [slope, mu, mu_binary, p_star, p_star_binary] {
            e.opt_f64(*v);
        }
        e.u32(u32::from(predicted_clusters.is_some()));
        e.usize(predicted_clusters.unwrap_or(0));
        e.opt_f64(*p_opt);
        self.ck.save(&self.dir.join("mu.bin"), KIND_MU, e);
    }

    /// Tiles of a streamed pass at per-pixel budgets `tau` / `tau_keep`.
    pub(crate) fn leaves(&self, tau: f64, tau_keep: f64) -> Tiles<'a> {
        Tiles {
            ck: self.ck,
            dir: self.dir.join(format!(
                "leaves-{:016x}-{:016x}",
                tau.to_bits(),
                tau_keep.to_bits()
            )),
        }
    }

    /// Projected tiles (clustering methods).
    pub(crate) fn projected(&self) -> Tiles<'a> {
        Tiles {
            ck: self.ck,
            dir: self.dir.join("projected"),
        }
    }
}

/// One tile of a streamed pass: its leaves, exact sums and quadtree statistics.
pub(crate) type TileResult = (Vec<Leaf>, Sums, TreeStats);

/// The per-tile files of one pass.
#[derive(Clone)]
pub(crate) struct Tiles<'a> {
    ck: &'a Checkpoint,
    dir: PathBuf,
}

impl Tiles<'_> {
    fn path(&self, index: usize) -> PathBuf {
        self.dir.join(format!("t{index:06}.bin"))
    }

    fn reused(&self) {
        self.ck.lock().tiles_reused += 1;
    }

    /// Tile `index` (covering `rect`) of a pass with `n_global` basis vectors and `width`
    /// image columns.
    pub(crate) fn load_leaves(
        &self,
        index: usize,
        rect: Rect,
        width: u32,
        n_global: usize,
    ) -> Option<TileResult> {
        let t = self.ck.load(&self.path(index), KIND_LEAVES, |d| {
            ensure(d.rect()? == rect, "tile rectangle")?;
            let sums = Sums {
                norm2: d.f64()?,
                loss2: d.f64()?,
            };
            let stats = TreeStats {
                splits_tried: d.usize()?,
                splits_taken: d.usize()?,
                mu_sum: d.f64()?,
                mu_count: d.usize()?,
            };
            let count = d.len(16)?;
            let mut leaves = Vec::with_capacity(count);
            for _ in 0..count {
                let leaf = Leaf {
                    rect: d.rect()?,
                    pixels: d.u32s()?,
                    u: d.f32s()?,
                    w: d.f32s()?,
                    sigma: d.f64s()?,
                    tails: d.f64s()?,
                };
                check_leaf(&leaf, rect, width, n_global)?;
                leaves.push(leaf);
            }
            Ok((leaves, sums, stats))
        })?;
        self.reused();
        Some(t)
    }

    pub(crate) fn save_leaves(&self, index: usize, rect: Rect, t: &TileResult) {
        let (leaves, sums, stats) = t;
        let mut e = Enc::default();
        e.rect(rect);
        e.f64(sums.norm2);
        e.f64(sums.loss2);
        e.usize(stats.splits_tried);
        e.usize(stats.splits_taken);
        e.f64(stats.mu_sum);
        e.usize(stats.mu_count);
        e.usize(leaves.len());
        for l in leaves {
            e.rect(l.rect);
            e.u32s(&l.pixels);
            e.f32s(&l.u);
            e.f32s(&l.w);
            e.f64s(&l.sigma);
            e.f64s(&l.tails);
        }
        self.ck.save(&self.path(index), KIND_LEAVES, e);
    }

    pub(crate) fn load_projected(
        &self,
        index: usize,
        rect: Rect,
        width: u32,
        n_global: usize,
    ) -> Option<TileData> {
        let t = self.ck.load(&self.path(index), KIND_PROJECTED, |d| {
            ensure(d.rect()? == rect, "tile rectangle")?;
            let pixels = d.u32s()?;
            let x = d.mat()?;
            let norm2 = d.f64()?;
            let loss2 = d.f64()?;
            let quad = d.f64s()?;
            ensure(
                pixels.iter().all(|&p| rect.contains(p % width, p / width)),
                "pixel outside the tile",
            )?;
            ensure(
                x.nrows() == pixels.len() && x.ncols() == n_global && quad.len() == x.nrows(),
                "projection shape",
            )?;
            Ok(TileData {
                rect,
                pixels,
                x: crate::rows::TileX::Columns(x),
                norm2,
                loss2,
                quad,
                rows: None,
            })
        })?;
        self.reused();
        Some(t)
    }

    pub(crate) fn save_projected(&self, index: usize, t: &TileData) {
        let mut e = Enc::default();
        e.rect(t.rect);
        e.u32s(&t.pixels);
        e.mat(t.x.view());
        e.f64(t.norm2);
        e.f64(t.loss2);
        e.f64s(&t.quad);
        self.ck.save(&self.path(index), KIND_PROJECTED, e);
    }
}

/// The shape invariants `assemble` relies on.
fn check_leaf(l: &Leaf, tile: Rect, width: u32, n_global: usize) -> Result<(), String> {
    let k = l.sigma.len();
    let inside = l.rect.x0 >= tile.x0
        && l.rect.y0 >= tile.y0
        && l.rect.x0 + l.rect.w <= tile.x0 + tile.w
        && l.rect.y0 + l.rect.h <= tile.y0 + tile.h;
    ensure(inside, "leaf outside its tile")?;
    ensure(
        l.pixels
            .iter()
            .all(|&p| l.rect.contains(p % width, p / width)),
        "pixel outside its leaf",
    )?;
    ensure(l.tails.len() == k + 1, "tails length")?;
    ensure(l.u.len() == l.pixels.len() * k, "U shape")?;
    ensure(l.w.len() == k * n_global, "W shape")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_vectors() {
        // Test vectors of the FNV reference (draft-eastlake-fnv).
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn sealed_files_reject_every_truncation_and_bit_flip() {
        let mut e = Enc::default();
        e.f64s(&[1.5, -0.0, f64::MIN_POSITIVE]);
        let bytes = seal(KIND_MU, e.0.clone());
        assert_eq!(open_payload(&bytes, KIND_MU).unwrap(), &e.0[..]);
        assert!(open_payload(&bytes, KIND_BASIS).is_err());
        for cut in 0..bytes.len() {
            assert!(
                open_payload(&bytes[..cut], KIND_MU).is_err(),
                "cut at {cut}"
            );
        }
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(open_payload(&b, KIND_MU).is_err(), "bit {bit}");
        }
    }

    #[test]
    fn decoder_refuses_lengths_past_the_end() {
        let mut e = Enc::default();
        e.u64(u64::MAX / 2);
        let mut d = Dec { buf: &e.0, pos: 0 };
        assert!(d.f64s().is_err());
        let mut e = Enc::default();
        e.usize(3);
        e.usize(1 << 40);
        let mut d = Dec { buf: &e.0, pos: 0 };
        assert!(d.mat().is_err());
    }
}
