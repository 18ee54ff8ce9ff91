//! Output paths checked before any work starts: a path that is one of the command's inputs, a
//! folder, something other than a regular file, or a place this process cannot write is
//! refused with the flag that named it, instead of failing after minutes of work.

use std::path::Path;

use anyhow::{Context, bail};

/// Whether `a` and `b` name the same existing file (the same inode, on Unix).
fn same_file(a: &Path, b: &Path) -> bool {
    let (Ok(ma), Ok(mb)) = (std::fs::metadata(a), std::fs::metadata(b)) else {
        return false;
    };
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        ma.dev() == mb.dev() && ma.ino() == mb.ino()
    }
    #[cfg(not(unix))]
    {
        let _ = (ma, mb);
        matches!((std::fs::canonicalize(a), std::fs::canonicalize(b)), (Ok(x), Ok(y)) if x == y)
    }
}

/// Whether `a` and `b` name the same file, existing or not: the same inode, or the same name
/// in the same (canonical) folder.
pub(crate) fn same_target(a: &Path, b: &Path) -> bool {
    let place = |p: &Path| {
        let dir = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Some((
            std::fs::canonicalize(dir).ok()?,
            p.file_name()?.to_os_string(),
        ))
    };
    same_file(a, b) || matches!((place(a), place(b)), (Some(x), Some(y)) if x == y)
}

/// Refuses `out` (named by `flag`, e.g. `-o`) unless a file can be written there: it must end
/// in a file name, be none of `inputs` (each with what it is, e.g. `("scene", path)`), be a
/// regular file that can be opened for writing if it exists, and lie in an existing folder
/// where this process can create files (tried with the atomic writer's temporary name).
pub(crate) fn check_output(flag: &str, out: &Path, inputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    let shown = out.display();
    let Some(name) = out.file_name() else {
        bail!("{flag} {shown} does not end in a file name");
    };
    for (what, input) in inputs {
        if same_file(out, input) {
            bail!(
                "{flag} {shown} is the {what} {}: writing it would destroy the input; name \
                 another file",
                input.display()
            );
        }
    }
    match std::fs::metadata(out) {
        Ok(m) if m.is_dir() => bail!("{flag} {shown} is a folder; name a file in it"),
        Ok(m) if !m.is_file() => {
            bail!("{flag} {shown} exists and is not a regular file (a device, FIFO or socket)")
        }
        Ok(_) => {
            std::fs::OpenOptions::new()
                .write(true)
                .open(out)
                .with_context(|| format!("{flag} {shown} exists and is not writable"))?;
        }
        // Not there yet (or its folder is not one): the folder is checked below.
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
            ) => {}
        Err(e) => return Err(e).with_context(|| format!("{flag} {shown} cannot be examined")),
    }
    let dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => bail!("{flag} {shown}: {} is not a folder", dir.display()),
        Err(e) => {
            return Err(e).with_context(|| format!("{flag} {shown}: folder {}", dir.display()));
        }
    }
    let probe = dir.join(compress::atomic::temp_name(
        &name.to_string_lossy(),
        std::process::id(),
    ));
    std::fs::File::create(&probe)
        .with_context(|| format!("{flag} {shown}: cannot create files in {}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_folders_and_missing_folders_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("cb.glb");
        std::fs::write(&scene, b"glTF").unwrap();
        let err = |out: &Path| {
            format!(
                "{:#}",
                check_output("-o", out, &[("scene", &scene)]).unwrap_err()
            )
        };
        assert!(err(&scene).contains("is the scene"), "{}", err(&scene));
        // The same file under another name (a hard link) is the same input.
        let link = dir.path().join("link.relight");
        std::fs::hard_link(&scene, &link).unwrap();
        assert!(err(&link).contains("is the scene"));
        assert!(err(dir.path()).contains("is a folder"));
        assert!(err(&scene.join("m.relight")).contains("is not a folder"));
        assert!(err(&dir.path().join("no/m.relight")).contains("folder"));
        assert!(err(Path::new("/dev/null")).contains("not a regular file"));
        assert!(err(Path::new("..")).contains("file name"));
        check_output("-o", &dir.path().join("m.relight"), &[("scene", &scene)]).unwrap();
        let m = dir.path().join("m.relight");
        assert!(same_target(&m, &dir.path().join("./m.relight")));
        assert!(!same_target(&m, &dir.path().join("n.relight")));
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 2, "the probe file is removed");
    }
}
