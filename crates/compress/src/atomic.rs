//! The one way relight writes a file, so that it is whole or absent: models, checkpoint files,
//! images, `.npy` matrices and analysis files all go through [`write_with`].
//!
//! The bytes go to `.NAME.tmpPID` in the destination's folder, are flushed and synced, and the
//! temporary file is renamed over `NAME` (atomic within one file system, so a reader sees the
//! old file or the new one, never a part). Any error, and a panic in the caller's writer,
//! removes the temporary file and leaves an existing `NAME` as it was. A process killed
//! mid-write leaves its temporary file behind: the first write of a later process into that
//! folder removes the temporary files of processes that no longer run.

use std::collections::HashSet;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// A write that failed: nothing was renamed into place, and the temporary file is gone.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {during}: {reason}", path.display())]
pub struct AtomicWriteError {
    /// The destination.
    pub path: PathBuf,
    /// The step that failed (creating, writing, syncing or renaming the temporary file).
    pub during: &'static str,
    /// The operating system's or the writer's error.
    pub reason: std::io::Error,
}

impl From<AtomicWriteError> for std::io::Error {
    /// The reason with its kind kept, and the step in its message (callers name the path).
    fn from(e: AtomicWriteError) -> Self {
        std::io::Error::new(e.reason.kind(), format!("{}: {}", e.during, e.reason))
    }
}

/// Writes the bytes `fill` produces to `path`, atomically (see the module documentation).
/// `fill` writes into a buffered temporary file; its error aborts the write.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), AtomicWriteError> {
    let fail = |during: &'static str| {
        move |reason: std::io::Error| AtomicWriteError {
            path: path.to_path_buf(),
            during,
            reason,
        }
    };
    let Some(name) = path.file_name() else {
        return Err(fail("naming the file")(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path does not end in a file name",
        )));
    };
    let dir = folder(path);
    remove_stale_temps_once(dir);
    let tmp = TempFile(dir.join(temp_name(&name.to_string_lossy(), std::process::id())));
    let file = File::create(&tmp.0).map_err(fail("creating the temporary file"))?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    fill(&mut w).map_err(fail("writing"))?;
    let file = w
        .into_inner()
        .map_err(|e| fail("writing")(e.into_error()))?;
    file.sync_all().map_err(fail("syncing"))?;
    drop(file);
    std::fs::rename(&tmp.0, path).map_err(fail("renaming the temporary file into place"))?;
    std::mem::forget(tmp);
    // The rename is durable once the folder is synced; a file system that cannot sync a
    // folder has still renamed the file.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// [`write_with`] of a byte slice.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    write_with(path, |w| w.write_all(bytes))
}

/// The temporary name [`write_with`] uses for `name` in process `pid`: `.NAME.tmpPID`.
pub fn temp_name(name: &str, pid: u32) -> String {
    format!(".{name}.tmp{pid}")
}

/// Whether process `pid` is running (on Linux, whether `/proc/PID` exists; elsewhere every
/// process is taken to run, so nothing is removed as stale).
pub fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Removes the temporary files of [`write_with`] in `dir` that belong to processes no longer
/// running, and returns how many it removed.
pub fn remove_stale_temps(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let own = std::process::id();
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        if pid != own
            && !process_alive(pid)
            && e.file_type().is_ok_and(|t| t.is_file())
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// The PID of a temporary file name `.NAME.tmpPID` (also the older `.NAME.tmp-PID`).
fn temp_owner(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    let (stem, pid) = rest.rsplit_once(".tmp")?;
    let pid = pid.strip_prefix('-').unwrap_or(pid);
    if stem.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// [`remove_stale_temps`] the first time this process writes into `dir` (a checkpoint
/// folder receives thousands of files; one scan is enough).
fn remove_stale_temps_once(dir: &Path) {
    static SEEN: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);
    let key = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let first = SEEN
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get_or_insert_with(HashSet::new)
        .insert(key);
    if first {
        remove_stale_temps(dir);
    }
}

/// The folder `path` is in (`.` for a bare file name).
fn folder(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// A temporary file removed when dropped (on an error or a panic); forgotten once renamed.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_write_replaces_the_file_whole() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.bin");
        write_bytes(&p, b"old").unwrap();
        write_with(&p, |w| {
            w.write_all(b"new ")?;
            w.write_all(&[7u8; 100_000])
        })
        .unwrap();
        let got = std::fs::read(&p).unwrap();
        assert_eq!(&got[..4], b"new ");
        assert_eq!(got.len(), 100_004);
        assert_eq!(listing(dir.path()), ["m.bin"]);
    }

    /// A writer that fails part way (as a full disk does) and one that panics leave the old
    /// file and no temporary file.
    #[test]
    fn a_failed_or_panicking_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("keep.png");
        std::fs::write(&p, b"the old image").unwrap();
        let e = write_with(&p, |w| {
            w.write_all(&[1u8; 200_000])?;
            Err(std::io::Error::from_raw_os_error(28))
        })
        .unwrap_err();
        assert_eq!(e.during, "writing");
        assert_eq!(e.reason.raw_os_error(), Some(28));
        let msg = e.to_string();
        assert!(
            msg.contains("keep.png") && msg.contains("No space left"),
            "{msg}"
        );
        assert_eq!(std::fs::read(&p).unwrap(), b"the old image");
        assert_eq!(listing(dir.path()), ["keep.png"]);

        let p2 = p.clone();
        let r = std::panic::catch_unwind(move || {
            let _ = write_with(&p2, |w| {
                w.write_all(b"half")?;
                panic!("a writer bug");
            });
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"the old image");
        assert_eq!(listing(dir.path()), ["keep.png"]);
    }

    /// Writing into a folder that does not exist, or over a folder, fails and names the path.
    #[test]
    fn bad_destinations_fail_with_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_bytes(&dir.path().join("no/such/m.bin"), b"x").unwrap_err();
        assert_eq!(e.during, "creating the temporary file");
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let e = write_bytes(&sub, b"x").unwrap_err();
        assert!(e.to_string().contains("sub"), "{e}");
        assert!(sub.is_dir());
        assert_eq!(listing(dir.path()), ["sub"]);
        assert!(write_bytes(Path::new("/"), b"x").is_err());
    }

    /// Temporary files of dead processes are removed by the next write into their folder;
    /// this process's own and other names are left alone.
    #[cfg(target_os = "linux")]
    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        // PIDs above the kernel's largest (4194304 on Linux) never run.
        let dead = 4_194_305 + 17;
        let stale = temp_name("m.relight", dead);
        let old_style = format!(".x.png.tmp-{dead}");
        let alive = temp_name("m.relight", std::process::id());
        for n in [
            &stale,
            &old_style,
            &alive,
            &".tmp12".to_string(),
            &"a.tmp1".to_string(),
        ] {
            std::fs::write(dir.path().join(n), b"t").unwrap();
        }
        assert_eq!(temp_owner(&stale), Some(dead));
        assert_eq!(temp_owner(".tmp12"), None);
        assert_eq!(temp_owner(".a.tmpx1"), None);
        write_bytes(&dir.path().join("other"), b"x").unwrap();
        let left = listing(dir.path());
        assert!(
            !left.contains(&stale) && !left.contains(&old_style),
            "{left:?}"
        );
        assert!(
            left.contains(&alive) && left.contains(&".tmp12".to_string()),
            "{left:?}"
        );
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(dead));
    }

    #[test]
    fn io_errors_keep_their_kind() {
        let e = AtomicWriteError {
            path: "p".into(),
            during: "syncing",
            reason: std::io::Error::from(std::io::ErrorKind::StorageFull),
        };
        let io: std::io::Error = e.into();
        assert_eq!(io.kind(), std::io::ErrorKind::StorageFull);
        assert!(io.to_string().starts_with("syncing: "));
    }
}
