//! Writing frames: PNG (display, sRGB) and OpenEXR (linear), each through
//! [`compress::atomic::write_with`], so that a full disk or a crash never leaves half a file
//! and never touches the file already there.

use std::io::{Seek, Write};
use std::path::Path;

use crate::Image;
use crate::error::RenderError;

fn write_error(path: &Path, reason: String) -> RenderError {
    RenderError::Write {
        path: path.to_path_buf(),
        reason,
    }
}

/// Encodes RGBA8 pixels as a PNG into `w` (an error of the writer is returned, never dropped).
fn encode_png(mut w: impl Write, width: u32, height: u32, rgba8: &[u8]) -> std::io::Result<()> {
    use image::ImageEncoder;
    // Encoded in memory first: the encoder writes its last chunk when it is dropped, where a
    // write error (a full disk) would be lost.
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(rgba8, width, height, image::ExtendedColorType::Rgba8)
        .map_err(|e| match e {
            image::ImageError::IoError(e) => e,
            other => std::io::Error::other(other.to_string()),
        })?;
    w.write_all(&bytes)?;
    w.flush()
}

/// Encodes a linear RGB image as a 32-bit float OpenEXR file into `w`.
fn encode_exr(w: impl Write + Seek, img: &Image) -> std::io::Result<()> {
    use exr::prelude::{Image as ExrImage, SpecificChannels, WritableImage};
    let width = img.width as usize;
    let channels = SpecificChannels::rgb(|exr::math::Vec2(x, y): exr::math::Vec2<usize>| {
        let p: [f32; 3] = img.rgb[y * width + x];
        (p[0], p[1], p[2])
    });
    ExrImage::from_channels((width, img.height as usize), channels)
        .write()
        .to_buffered(w)
        .map_err(|e| match e {
            exr::error::Error::Io(e) => e,
            other => std::io::Error::other(other.to_string()),
        })
}

/// Writes RGBA8 pixels (row 0 at the top, `w × h × 4` bytes) as a PNG.
pub fn save_png(path: &Path, w: u32, h: u32, rgba8: &[u8]) -> Result<(), RenderError> {
    if rgba8.len() as u64 != w as u64 * h as u64 * 4 || w == 0 || h == 0 {
        return Err(write_error(
            path,
            format!("{} bytes for a {w}×{h} RGBA8 image", rgba8.len()),
        ));
    }
    compress::atomic::write_with(path, |f| encode_png(f, w, h, rgba8))
        .map_err(|e| write_error(path, format!("{}: {}", e.during, e.reason)))
}

/// Writes a linear RGB image as a 32-bit float OpenEXR file.
pub fn save_exr(path: &Path, img: &Image) -> Result<(), RenderError> {
    if img.rgb.len() as u64 != img.width as u64 * img.height as u64 || img.width == 0 {
        return Err(write_error(
            path,
            format!(
                "{} pixels for a {}×{} image",
                img.rgb.len(),
                img.width,
                img.height
            ),
        ));
    }
    compress::atomic::write_with(path, |f| encode_exr(f, img))
        .map_err(|e| write_error(path, format!("{}: {}", e.during, e.reason)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer that takes `room` bytes and then fails as a full disk does.
    struct FullDisk {
        room: usize,
        written: Vec<u8>,
    }

    impl Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.written.len() >= self.room {
                return Err(std::io::Error::from_raw_os_error(28));
            }
            let n = buf.len().min(self.room - self.written.len());
            self.written.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// The encoder hands a full disk's error back, at every point of the file.
    #[test]
    fn a_full_disk_is_an_error_at_any_byte() {
        let (w, h) = (8u32, 8u32);
        let rgba: Vec<u8> = (0..w * h * 4).map(|i| (i * 7) as u8).collect();
        let mut whole = Vec::new();
        encode_png(&mut whole, w, h, &rgba).unwrap();
        for room in [0, 1, 8, 33, whole.len() / 2, whole.len() - 1] {
            let mut disk = FullDisk {
                room,
                written: Vec::new(),
            };
            let e = encode_png(&mut disk, w, h, &rgba).unwrap_err();
            assert_eq!(e.raw_os_error(), Some(28), "room {room}: {e}");
        }
    }

    /// `encode_png` gives the bytes `image`'s own PNG writer gives (same encoder settings).
    #[test]
    fn png_bytes_are_the_image_crates() {
        let (w, h) = (5u32, 3u32);
        let rgba: Vec<u8> = (0..w * h * 4).map(|i| (i * 13) as u8).collect();
        let mut ours = Vec::new();
        encode_png(&mut ours, w, h, &rgba).unwrap();
        let mut theirs = std::io::Cursor::new(Vec::new());
        image::RgbaImage::from_raw(w, h, rgba)
            .unwrap()
            .write_to(&mut theirs, image::ImageFormat::Png)
            .unwrap();
        assert_eq!(ours, theirs.into_inner());
    }
}
