//! Writing frames: PNG (display, sRGB) and OpenEXR (linear), each written to a temporary file
//! in the destination's folder and renamed into place, so a crash never leaves half a file.

use std::path::{Path, PathBuf};

use crate::Image;
use crate::error::RenderError;

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

fn finish(tmp: &Path, path: &Path, result: Result<(), String>) -> Result<(), RenderError> {
    let err = |reason: String| RenderError::Write {
        path: path.to_path_buf(),
        reason,
    };
    if let Err(reason) = result {
        let _ = std::fs::remove_file(tmp);
        return Err(err(reason));
    }
    std::fs::rename(tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(tmp);
        err(e.to_string())
    })
}

/// Writes RGBA8 pixels (row 0 at the top, `w × h × 4` bytes) as a PNG.
pub fn save_png(path: &Path, w: u32, h: u32, rgba8: &[u8]) -> Result<(), RenderError> {
    if rgba8.len() as u64 != w as u64 * h as u64 * 4 {
        return Err(RenderError::Write {
            path: path.to_path_buf(),
            reason: format!("{} bytes for a {w}×{h} RGBA8 image", rgba8.len()),
        });
    }
    let tmp = temp_path(path);
    let result = image::RgbaImage::from_raw(w, h, rgba8.to_vec())
        .ok_or_else(|| "image buffer size mismatch".to_string())
        .and_then(|img| {
            img.save_with_format(&tmp, image::ImageFormat::Png)
                .map_err(|e| e.to_string())
        });
    finish(&tmp, path, result)
}

/// Writes a linear RGB image as a 32-bit float OpenEXR file.
pub fn save_exr(path: &Path, img: &Image) -> Result<(), RenderError> {
    if img.rgb.len() as u64 != img.width as u64 * img.height as u64 || img.width == 0 {
        return Err(RenderError::Write {
            path: path.to_path_buf(),
            reason: format!(
                "{} pixels for a {}×{} image",
                img.rgb.len(),
                img.width,
                img.height
            ),
        });
    }
    let tmp = temp_path(path);
    let w = img.width as usize;
    let result = exr::prelude::write_rgb_file(&tmp, w, img.height as usize, |x, y| {
        let p = img.rgb[y * w + x];
        (p[0], p[1], p[2])
    })
    .map_err(|e| e.to_string());
    finish(&tmp, path, result)
}
