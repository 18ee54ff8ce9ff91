//! The lock a bake holds on its output: `OUT.lock` beside `OUT`, holding the owner's PID and
//! an exclusive advisory lock (`flock`) for the whole bake, so that a second bake of the same
//! output is refused instead of deleting the first one's `OUT.partial/`. The operating system
//! drops the lock when its owner dies, however it dies; the file it leaves behind names a dead
//! PID and the next bake takes it over with a message.

use std::fs::{File, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

/// An output's lock, released (and its file removed) when dropped.
#[derive(Debug)]
pub(crate) struct OutputLock {
    path: PathBuf,
    /// Held open: closing it releases the lock.
    file: File,
}

/// `OUT.lock` beside `out`.
pub(crate) fn lock_path(out: &Path) -> PathBuf {
    let mut name = out
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "scene.relight".into());
    name.push(".lock");
    out.with_file_name(name)
}

fn read_pid(file: &mut File) -> Option<u32> {
    let mut s = String::new();
    file.rewind().ok()?;
    file.read_to_string(&mut s).ok()?;
    s.trim().parse().ok()
}

/// Whether `file` is still the file at `path` (another bake may have removed the file it
/// opened, and created a new one, between the open and the lock).
fn still_at(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), std::fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        path.exists()
    }
}

impl OutputLock {
    /// Takes the lock of `out` for this process, or says which process holds it. A lock file
    /// left by a process that died is taken over, with a message on stderr.
    pub(crate) fn acquire(out: &Path) -> anyhow::Result<Self> {
        let path = lock_path(out);
        let own = std::process::id();
        for _ in 0..8 {
            let mut file = File::options()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .with_context(|| format!("creating the lock file {}", path.display()))?;
            let previous = read_pid(&mut file);
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => bail!(
                    "another bake ({}) is writing {}: it holds {}; wait for it to finish or \
                     stop it",
                    previous.map_or("PID unknown".to_string(), |p| format!("PID {p}")),
                    out.display(),
                    path.display()
                ),
                // A file system without advisory locks: the PID in the file decides.
                Err(TryLockError::Error(e)) if e.kind() == std::io::ErrorKind::Unsupported => {
                    if let Some(p) =
                        previous.filter(|&p| p != own && compress::atomic::process_alive(p))
                    {
                        bail!(
                            "another bake (PID {p}) is writing {}: {} names it",
                            out.display(),
                            path.display()
                        );
                    }
                }
                Err(TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("locking {}", path.display()));
                }
            }
            if !still_at(&file, &path) {
                continue;
            }
            // Read again under the lock: the owner may have rewritten it meanwhile.
            if let Some(p) = read_pid(&mut file).filter(|&p| p != own) {
                let state = if compress::atomic::process_alive(p) {
                    "which no longer holds it"
                } else {
                    "which is no longer running"
                };
                eprintln!(
                    "taking over the lock {} left by PID {p}, {state}",
                    path.display()
                );
            }
            // From here the lock is ours: dropping it on an error removes the file.
            let mut lock = Self { path, file };
            let file = &mut lock.file;
            file.set_len(0)
                .and_then(|()| file.rewind())
                .and_then(|()| writeln!(file, "{own}"))
                .and_then(|()| file.sync_all())
                .with_context(|| format!("writing the lock file {}", lock.path.display()))?;
            return Ok(lock);
        }
        bail!(
            "could not take the lock {}: it kept being replaced by other bakes",
            path.display()
        )
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked, so a bake waiting to lock this file finds it gone.
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_and_a_dead_owner_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.relight");
        let lock = OutputLock::acquire(&out).unwrap();
        let text = std::fs::read_to_string(&lock.path).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        // flock locks belong to the open file, so a second open in this process conflicts
        // as another process's would.
        let e = OutputLock::acquire(&out).unwrap_err().to_string();
        assert!(
            e.contains("another bake") && e.contains(&std::process::id().to_string()),
            "{e}"
        );
        drop(lock);
        assert!(!lock_path(&out).exists());
        // A file left by a dead process (PIDs above the kernel's limit never run).
        std::fs::write(lock_path(&out), "4194999\n").unwrap();
        let lock = OutputLock::acquire(&out).unwrap();
        let text = std::fs::read_to_string(&lock.path).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
    }
}
