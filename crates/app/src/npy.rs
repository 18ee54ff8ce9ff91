//! Minimal `.npy` (NumPy format 1.0) reader and writer for f32 matrices, so anyone can check the
//! uncompressed transport with `numpy.load`.

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::Path;

use anyhow::{Context, bail, ensure};

const MAGIC: &[u8] = b"\x93NUMPY";

fn header(rows: usize, cols: usize) -> Vec<u8> {
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + header length (2) + dict, padded with spaces to a multiple of 64,
    // ending in a newline.
    let unpadded = MAGIC.len() + 4 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let mut h = Vec::with_capacity(unpadded + pad);
    h.extend_from_slice(MAGIC);
    h.extend_from_slice(&[1, 0]);
    h.extend_from_slice(&((dict.len() + pad + 1) as u16).to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h.extend(std::iter::repeat_n(b' ', pad));
    h.push(b'\n');
    h
}

/// Writes a row-major `rows × cols` f32 matrix, produced by `fill` in chunks of rows, to `path`
/// through [`compress::atomic::write_with`] (whole or not at all; an error names the path).
/// `fill(first_row, out)` fills `out` with the rows starting at `first_row`.
pub(crate) fn write_f32_rows(
    path: &Path,
    rows: usize,
    cols: usize,
    chunk_rows: usize,
    mut fill: impl FnMut(usize, &mut [f32]) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut fill_error = None;
    let result = compress::atomic::write_with(path, |w| {
        w.write_all(&header(rows, cols))?;
        let mut buf = vec![0f32; chunk_rows.max(1) * cols];
        let mut row = 0;
        while row < rows {
            let n = chunk_rows.max(1).min(rows - row);
            let chunk = &mut buf[..n * cols];
            if let Err(e) = fill(row, chunk) {
                let msg = format!("{e:#}");
                fill_error = Some(e);
                return Err(std::io::Error::other(msg));
            }
            for v in chunk.iter() {
                w.write_all(&v.to_le_bytes())?;
            }
            row += n;
        }
        Ok(())
    });
    match (result, fill_error) {
        (Ok(()), _) => Ok(()),
        (Err(_), Some(e)) => Err(e.context(format!("writing {}", path.display()))),
        (Err(e), None) => Err(e.into()),
    }
}

/// Reads a 2-D little-endian f32 `.npy` matrix of at most `max_values` entries:
/// `(rows, cols, data)`. Only a regular file is opened, and the data is read only once its
/// declared size matches the file's.
pub(crate) fn read_f32_matrix(
    path: &Path,
    max_values: usize,
) -> anyhow::Result<(usize, usize, Vec<f32>)> {
    let meta = std::fs::metadata(path).with_context(|| format!("opening {}", path.display()))?;
    ensure!(meta.is_file(), "{} is not a regular file", path.display());
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut r = BufReader::new(file);
    let mut pre = [0u8; 10];
    r.read_exact(&mut pre)
        .with_context(|| format!("{}: too short for a .npy file", path.display()))?;
    ensure!(&pre[..6] == MAGIC, "{}: not a .npy file", path.display());
    let hlen = match pre[6] {
        1 => u16::from_le_bytes([pre[8], pre[9]]) as usize,
        2 | 3 => {
            let mut more = [0u8; 2];
            r.read_exact(&mut more)?;
            u32::from_le_bytes([pre[8], pre[9], more[0], more[1]]) as usize
        }
        v => bail!("{}: unsupported .npy version {v}", path.display()),
    };
    let mut h = vec![0u8; hlen];
    r.read_exact(&mut h)?;
    let h = String::from_utf8_lossy(&h);
    ensure!(
        h.contains("'descr': '<f4'") && h.contains("'fortran_order': False"),
        "{}: expected a C-ordered little-endian f32 array, header says {h}",
        path.display()
    );
    let shape = h
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .with_context(|| format!("{}: no shape in header", path.display()))?;
    let dims: Vec<usize> = shape
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()
        .with_context(|| format!("{}: bad shape ({shape})", path.display()))?;
    ensure!(
        dims.len() == 2,
        "{}: expected a 2-D array, shape ({shape})",
        path.display()
    );
    let (rows, cols) = (dims[0], dims[1]);
    let count = rows
        .checked_mul(cols)
        .filter(|&c| c <= max_values)
        .with_context(|| {
            format!(
                "{}: shape ({shape}) has more than the {max_values} entries expected",
                path.display()
            )
        })?;
    let header_len = (if pre[6] == 1 { 10 } else { 12 } + hlen) as u64;
    let data_len = meta.len().saturating_sub(header_len);
    ensure!(
        data_len == count as u64 * 4,
        "{}: {}: shape ({shape}) needs {} bytes of data, file has {data_len}",
        path.display(),
        if data_len < count as u64 * 4 {
            "truncated"
        } else {
            "extra bytes"
        },
        count * 4,
    );
    let mut bytes = Vec::with_capacity(count * 4);
    r.take(count as u64 * 4).read_to_end(&mut bytes)?;
    ensure!(
        bytes.len() == count * 4,
        "{}: truncated while read: {} of {} bytes",
        path.display(),
        bytes.len(),
        count * 4
    );
    let data = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok((rows, cols, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let dir = std::env::temp_dir().join(format!("relight-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.npy");
        let (rows, cols) = (5, 7);
        write_f32_rows(&path, rows, cols, 2, |first, out| {
            for (k, v) in out.iter_mut().enumerate() {
                *v = (first * cols + k) as f32 * 0.5;
            }
            Ok(())
        })
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let (r, c, data) = read_f32_matrix(&path, 35).unwrap();
        assert!(read_f32_matrix(&path, 34).is_err());
        assert_eq!((r, c), (rows, cols));
        assert_eq!(data[34], 17.0);
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let err = read_f32_matrix(&path, 35).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A failed write (here the rows' producer; a full disk goes the same way) keeps the old
    /// file and leaves no temporary or `.partial` file.
    #[test]
    fn a_failed_write_leaves_the_old_file_alone() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("T.npy");
        std::fs::write(&path, b"old").unwrap();
        let err = write_f32_rows(&path, 8, 3, 2, |first, _| {
            anyhow::ensure!(first < 4, "row {first} cannot be traced");
            Ok(())
        })
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("T.npy") && msg.contains("row 4"), "{msg}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1);
        // A folder that does not exist: the error names the path.
        let missing = dir.path().join("no/T.npy");
        let msg = format!(
            "{:#}",
            write_f32_rows(&missing, 1, 1, 1, |_, _| Ok(())).unwrap_err()
        );
        assert!(msg.contains("no/T.npy"), "{msg}");
    }
}
