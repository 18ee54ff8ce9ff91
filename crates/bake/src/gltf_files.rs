//! The files a glTF scene reads: the scene file itself and the buffers and images its URIs
//! name. Each is read only if it is a regular file (never a FIFO, device or folder), within
//! the scene's folder unless [`LoadOptions::allow_outside_paths`] says otherwise, and never
//! more than it may hold: a buffer is read up to its `byteLength`, and every file is held to
//! [`MAX_FILE_BYTES`] and a scene's files together to [`MAX_SCENE_BYTES`].
//!
//! The `gltf` crate's own importer reads a URI whole, whatever it names (`/dev/zero` grows
//! without end, a FIFO blocks forever), and panics on a percent escape that is not UTF-8, so
//! only `data:` URIs and the GLB chunk are left to it.

use std::io::Read;
use std::path::{Path, PathBuf};

/// Most bytes one file of a scene (the `.gltf` / `.glb`, a buffer, an image) may hold: 2 GiB,
/// as much as the largest environment map's pixels (`render::MAX_ENV_PIXELS` as f32 RGB).
pub const MAX_FILE_BYTES: u64 = 2 << 30;

/// Most bytes a scene's files may hold together: 4 GiB.
pub const MAX_SCENE_BYTES: u64 = 4 << 30;

/// How [`crate::gltf_load::load_scene_with`] may reach a scene's external files.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Follow URIs (and symbolic links) that lead outside the scene file's folder.
    pub allow_outside_paths: bool,
}

/// The bytes read so far for one scene, against [`MAX_SCENE_BYTES`].
#[derive(Debug, Default)]
pub(crate) struct Budget {
    used: u64,
}

impl Budget {
    fn take(&mut self, bytes: u64) -> Result<(), String> {
        if self.used.saturating_add(bytes) > MAX_SCENE_BYTES {
            return Err(format!(
                "the scene's files would hold more than {} GiB together (the limit)",
                MAX_SCENE_BYTES >> 30
            ));
        }
        self.used += bytes;
        Ok(())
    }
}

/// What kind of file a non-regular path is, for messages.
fn kind_of(t: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a named pipe (FIFO)";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() { "a folder" } else { "not a file" }
}

/// Reads the regular file `path`: all of it (refused if larger than `cap`), or, when `want`
/// is given, its first `want` bytes (refused if it is shorter). The file is checked before it
/// is opened, so a FIFO is never opened (opening one blocks until a writer comes). The errors
/// do not repeat the path.
pub(crate) fn read_regular(
    path: &Path,
    want: Option<u64>,
    cap: u64,
    budget: &mut Budget,
) -> std::io::Result<Vec<u8>> {
    let refuse = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, m);
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(refuse(format!(
            "is {}, not a regular file",
            kind_of(meta.file_type())
        )));
    }
    let len = meta.len();
    let n = match want {
        Some(n) if n > cap => {
            return Err(refuse(format!(
                "byteLength {n} is more than the {} GiB a buffer may hold",
                cap >> 30
            )));
        }
        Some(n) if len < n => {
            return Err(refuse(format!(
                "has {len} bytes, fewer than the {n} its byteLength declares"
            )));
        }
        Some(n) => n,
        None if len > cap => {
            return Err(refuse(format!(
                "has {len} bytes, more than the {} GiB one file of a scene may hold",
                cap >> 30
            )));
        }
        None => len,
    };
    budget.take(n).map_err(refuse)?;
    let file = std::fs::File::open(path)?;
    if !file.metadata()?.is_file() {
        return Err(refuse("is no longer a regular file".into()));
    }
    let mut bytes = Vec::with_capacity(n as usize);
    file.take(n).read_to_end(&mut bytes)?;
    if (bytes.len() as u64) < n {
        return Err(refuse(format!(
            "ended after {} of {n} bytes while it was read",
            bytes.len()
        )));
    }
    Ok(bytes)
}

/// A URI that names a file: the path it resolves to (relative to `base`, the scene's folder),
/// checked against `options`. `None` for a `data:` URI; an error for another scheme.
pub(crate) fn resolve(
    uri: &str,
    base: &Path,
    options: LoadOptions,
) -> Result<Option<PathBuf>, String> {
    let path = if uri.starts_with("data:") {
        return Ok(None);
    } else if let Some(rest) = uri
        .strip_prefix("file://")
        .or_else(|| uri.strip_prefix("file:"))
    {
        PathBuf::from(percent_decode(rest)?)
    } else if let Some((scheme, _)) = uri.split_once(':') {
        return Err(format!(
            "the URI scheme {scheme:?} is not supported (only relative paths, file: and data:)"
        ));
    } else {
        base.join(percent_decode(uri)?)
    };
    if options.allow_outside_paths {
        return Ok(Some(path));
    }
    let real = std::fs::canonicalize(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let folder = std::fs::canonicalize(base).map_err(|e| format!("{}: {e}", base.display()))?;
    if !real.starts_with(&folder) {
        return Err(format!(
            "{uri:?} leads to {}, outside the scene's folder {} (`relight bake \
             --allow-outside-paths` allows it)",
            real.display(),
            folder.display()
        ));
    }
    Ok(Some(real))
}

/// Decodes the `%XX` escapes of a URI path (RFC 3986); the result must be UTF-8.
fn percent_decode(s: &str) -> Result<String, String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = b
                .get(i + 1..i + 3)
                .and_then(|h| std::str::from_utf8(h).ok());
            let Some(v) = hex.and_then(|h| u8::from_str_radix(h, 16).ok()) else {
                return Err(format!(
                    "the URI {s:?} has a bad percent escape at byte {i}"
                ));
            };
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).map_err(|_| format!("the URI {s:?} decodes to bytes that are not UTF-8"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percent_escapes_decode_or_fail_cleanly() {
        assert_eq!(percent_decode("a%20b.bin").unwrap(), "a b.bin");
        assert_eq!(percent_decode("%C3%A9").unwrap(), "é");
        assert!(percent_decode("%FF").unwrap_err().contains("not UTF-8"));
        assert!(
            percent_decode("a%2")
                .unwrap_err()
                .contains("percent escape")
        );
        assert!(percent_decode("%zz").is_err());
    }

    #[test]
    fn schemes() {
        let base = Path::new(".");
        let open = LoadOptions {
            allow_outside_paths: true,
        };
        assert_eq!(resolve("data:,x", base, LoadOptions::default()), Ok(None));
        assert!(
            resolve("http://x/y.bin", base, open)
                .unwrap_err()
                .contains("\"http\"")
        );
        assert_eq!(
            resolve("file:///dev/zero", base, open),
            Ok(Some(PathBuf::from("/dev/zero")))
        );
    }

    #[test]
    fn the_budget_is_shared() {
        let mut b = Budget::default();
        b.take(MAX_SCENE_BYTES - 1).unwrap();
        assert!(b.take(2).is_err());
        b.take(1).unwrap();
    }
}
