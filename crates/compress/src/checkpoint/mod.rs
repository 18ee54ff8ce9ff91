//! Resumable compression: a directory of finished work that a killed run picks up again.
//!
//! The expensive part of a bake is tracing rows, which happens inside [`crate::compress`]: the
//! global basis sample, the μ estimate and every tile. A [`Checkpoint`] keeps, beside the
//! output, each of these results once it is complete, with exact f64/f32 bits, so a resumed run
//! ([`crate::compress_with_checkpoint`]) skips them and produces the same model bit for bit
//! (every result is a deterministic function of the inputs, on any number of threads: tile
//! results do not depend on thread scheduling, sums are reduced in tile order, and faer splits
//! its work into a fixed number of tasks, [`crate::FAER_TASKS`]).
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

mod codec;
mod stages;
mod store;

pub(crate) use stages::{Attempt, TileResult};
pub use store::CheckpointStats;

use crate::{CompressSettings, TransportSource};
use store::Store;

/// Version of the checkpoint files; a resume refuses other versions through the manifest.
const FORMAT: u32 = 3;
const MANIFEST: &str = "manifest.json";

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
    /// Where the results are read and written.
    store: Store,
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
            crate::atomic::write_bytes(&manifest, text.as_bytes())
                .map_err(|e| io_err(&manifest)(e.into()))?;
        }
        Ok(Checkpoint {
            dir: dir.to_path_buf(),
            settings: settings_key,
            source: source_key,
            resumed,
            discarded,
            store: Store::default(),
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
        self.store.stats()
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
            store: &self.store,
            dir: self.dir.join(format!("s{sample_rows}")),
            sample_rows,
        }
    }

    /// The sample sizes of loaded bases since the last call, in order: a fit that follows them
    /// must first replay them on its basis cache, to start from the state an uninterrupted run
    /// would have.
    pub(crate) fn take_replays(&self) -> Vec<usize> {
        self.store.take_replays()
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

/// Whether `dir` holds nothing but temporary files of [`crate::atomic::write_with`] (a run killed before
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
}
