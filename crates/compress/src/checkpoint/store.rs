//! Where a checkpoint's results are read and written: sealed files, each written whole or not
//! at all, and the counts of what was reused.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};

use crate::checkpoint::codec::{Dec, Enc, open_payload, seal};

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

/// The files of one checkpoint: loading checks each, saving stops at the first failure.
#[derive(Debug, Default)]
pub(super) struct Store {
    stats: Mutex<CheckpointStats>,
    disabled: AtomicBool,
    /// Sample sizes whose basis was loaded, so the run's basis cache has not seen them yet.
    replay: Mutex<Vec<usize>>,
}

impl Store {
    /// What was saved and reused so far.
    pub(super) fn stats(&self) -> CheckpointStats {
        self.lock().clone()
    }

    /// The counts, to update.
    pub(super) fn lock(&self) -> MutexGuard<'_, CheckpointStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Records a loaded basis of `sample_rows` rows, which the basis cache must replay.
    pub(super) fn push_replay(&self, sample_rows: usize) {
        self.replay
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(sample_rows);
    }

    /// The sample sizes of loaded bases since the last call, in order.
    pub(super) fn take_replays(&self) -> Vec<usize> {
        std::mem::take(&mut *self.replay.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// Reads and checks one file; `None` when it is missing or damaged (then recorded).
    pub(super) fn load<T>(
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
    pub(super) fn save(&self, path: &Path, kind: u32, payload: Enc) {
        if self.disabled.load(Ordering::Relaxed) {
            return;
        }
        let bytes = seal(kind, payload.0);
        let result = path
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|()| Ok(crate::atomic::write_bytes(path, &bytes)?));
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
