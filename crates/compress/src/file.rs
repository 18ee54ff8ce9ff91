//! The `.relight` model file (DESIGN §6): one little-endian, versioned file with a checksummed
//! header and checksummed sections at 64-byte aligned offsets, so that arrays can be mapped and
//! uploaded without copies.
//!
//! Layout (version 2):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `RELIGHT\0` |
//! | 8 | 4 | version (2) |
//! | 12 | 4 | header size in bytes (fixed part + section table) |
//! | 16 | 16 | width, height, cube R, N (u32 each) |
//! | 32 | 40 | tolerance, ‖T‖, global loss, block loss, rel. error (f64 each) |
//! | 72 | 4 | section count |
//! | 76 | 4 | CRC32 of the header with this field zeroed |
//! | 80 | 32·k | section table: id u32, element size u32, offset u64, length in bytes u64, CRC32 u32, 0 u32 |
//!
//! Sections (id: content, element): 1 method (UTF-8), 2 meta JSON (UTF-8), 3 `V_g` (f32, l·N),
//! 4 blocks (64-byte records: x0 y0 w h p n as u32, 8 zero bytes, pixel/u/w/sigma offsets as u64),
//! 5 pixels (u32), 6 U (f32), 7 W (f32), 8 σ (f32), 9 albedo (3·f32), 10 mask (u8),
//! 11 normal (3·f32), 12 lit lights (u32: when present, `V_g` is the selection of these cube
//! texels and section 3 is empty), 13 image accuracy (empty, or worst and median RMS image
//! error as f64, probe count u32, 0 u32, probe-set fingerprint u64, then the worst probe's
//! name in UTF-8). Albedo, mask and normal hold either one entry per pixel or none.
//!
//! Version 1 files predate the image accuracy; they are refused with a request to re-bake.

use std::path::Path;

use crate::accuracy::ImageAccuracy;
use crate::model::{Block, ErrorStats, Model};

/// File magic.
pub const MAGIC: [u8; 8] = *b"RELIGHT\0";
/// The format version this crate writes and reads.
pub const VERSION: u32 = 2;
/// Section alignment in bytes.
pub const ALIGN: usize = 64;

const FIXED: usize = 80;
const ENTRY: usize = 32;
const BLOCK_RECORD: usize = 64;

const SECTIONS: [(u32, &str, u32); 13] = [
    (1, "method", 1),
    (2, "meta", 1),
    (3, "basis", 4),
    (4, "blocks", BLOCK_RECORD as u32),
    (5, "pixels", 4),
    (6, "u", 4),
    (7, "w", 4),
    (8, "sigma", 4),
    (9, "albedo", 12),
    (10, "mask", 1),
    (11, "normal", 12),
    (12, "lit", 4),
    (13, "accuracy", 1),
];

/// Errors reading, writing or validating a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Reading or writing the file failed.
    #[error("model file i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The file does not start with `RELIGHT\0`.
    #[error("not a relight model (bad magic)")]
    BadMagic,
    /// The file was written by another version of the format.
    #[error(
        "unsupported model version {found} (this build reads version {supported}): version 1 \
         models predate the image-error accuracy; re-bake the scene with this build"
    )]
    UnsupportedVersion {
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The file ends before the named part does.
    #[error("model file truncated: {section} needs {needed} bytes, the file has {len}")]
    Truncated {
        /// Header or section name.
        section: &'static str,
        /// Bytes needed.
        needed: u64,
        /// Bytes in the file.
        len: u64,
    },
    /// A checksum does not match: the named part is corrupt.
    #[error("model file checksum mismatch in {section}")]
    Checksum {
        /// Header or section name.
        section: &'static str,
    },
    /// Sizes or offsets contradict each other.
    #[error("inconsistent model: {0}")]
    Inconsistent(String),
}

fn bad(msg: String) -> ModelError {
    ModelError::Inconsistent(msg)
}

/// Section 13: the image accuracy, empty for none.
fn accuracy_bytes(a: Option<&ImageAccuracy>) -> Vec<u8> {
    let Some(a) = a else { return Vec::new() };
    let mut out = Vec::new();
    out.extend_from_slice(&a.worst.to_le_bytes());
    out.extend_from_slice(&a.median.to_le_bytes());
    out.extend_from_slice(&a.probes.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&a.fingerprint.to_le_bytes());
    out.extend_from_slice(a.worst_probe.as_bytes());
    out
}

fn accuracy_from(d: &[u8]) -> Result<Option<ImageAccuracy>, ModelError> {
    if d.is_empty() {
        return Ok(None);
    }
    if d.len() < 32 {
        return Err(bad(format!(
            "accuracy section has {} bytes, fewer than 32",
            d.len()
        )));
    }
    let f = |o: usize| f64::from_le_bytes(d[o..o + 8].try_into().unwrap_or([0; 8]));
    let worst_probe = String::from_utf8(d[32..].to_vec())
        .map_err(|_| bad("accuracy section's probe name is not UTF-8".into()))?;
    Ok(Some(ImageAccuracy {
        worst: f(0),
        median: f(8),
        probes: u32::from_le_bytes(d[16..20].try_into().unwrap_or([0; 4])),
        fingerprint: u64::from_le_bytes(d[24..32].try_into().unwrap_or([0; 8])),
        worst_probe,
    }))
}

fn align(x: usize) -> usize {
    x.div_ceil(ALIGN) * ALIGN
}

impl Model {
    /// Checks that every length and offset agrees with the header (what the reader enforces).
    pub fn validate(&self) -> Result<(), ModelError> {
        let pixels = self.width as usize * self.height as usize;
        let n_global = self.n_global as usize;
        // `l·N` in checked u64 arithmetic: a damaged header's `R` may be anything up to 2³²
        // (found by `cargo fuzz run model_reader`, fuzz/README.md). Once it matches the basis
        // length, `lights()` cannot overflow either.
        let cube = self.cube as u64;
        let lights = (cube * cube).checked_mul(6);
        if !self.lit.is_empty() {
            let l = lights.unwrap_or(u64::MAX);
            if self.lit.len() != n_global || !self.basis.is_empty() {
                return Err(bad(format!(
                    "{} lit lights and {} basis floats for N = {n_global}: a selection basis \
                     has N lights and no floats",
                    self.lit.len(),
                    self.basis.len()
                )));
            }
            if self.lit.windows(2).any(|w| w[0] >= w[1]) || self.lit.iter().any(|&j| j as u64 >= l)
            {
                return Err(bad(format!(
                    "lit lights are not increasing cube texels below l = 6·{}²",
                    self.cube
                )));
            }
        } else if lights.and_then(|l| l.checked_mul(n_global as u64))
            != Some(self.basis.len() as u64)
        {
            return Err(bad(format!(
                "basis has {} floats, expected l·N = 6·{}²·{}",
                self.basis.len(),
                self.cube,
                n_global
            )));
        }
        for (name, len) in [
            ("albedo", self.albedo.len()),
            ("mask", self.mask.len()),
            ("normal", self.normal.len()),
        ] {
            if len != 0 && len != pixels {
                return Err(bad(format!(
                    "{name} has {len} entries, expected 0 or {pixels}"
                )));
            }
        }
        for (i, b) in self.blocks.iter().enumerate() {
            let (p, n) = (b.p as u64, b.n as u64);
            let checks = [
                ("pixels", b.pixel_offset.checked_add(p), self.pixels.len()),
                ("u", b.u_offset.checked_add(p * n), self.u.len()),
                (
                    "w",
                    b.w_offset.checked_add(n * n_global as u64),
                    self.w.len(),
                ),
                ("sigma", b.sigma_offset.checked_add(n), self.sigma.len()),
            ];
            for (what, end, len) in checks {
                if end.is_none_or(|e| e > len as u64) {
                    return Err(bad(format!(
                        "block {i} reaches past the end of {what} ({len} entries)"
                    )));
                }
            }
            if b.x0 as u64 + b.w as u64 > self.width as u64
                || b.y0 as u64 + b.h as u64 > self.height as u64
            {
                return Err(bad(format!("block {i} rectangle lies outside the image")));
            }
        }
        if let Some(&p) = self.pixels.iter().find(|&&p| p as usize >= pixels) {
            return Err(bad(format!(
                "pixel index {p} outside the {}×{} image",
                self.width, self.height
            )));
        }
        Ok(())
    }

    /// Serialises the model (format version [`VERSION`]).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut blocks = Vec::with_capacity(self.blocks.len() * BLOCK_RECORD);
        for b in &self.blocks {
            for v in [b.x0, b.y0, b.w, b.h, b.p, b.n, 0, 0] {
                blocks.extend_from_slice(&v.to_le_bytes());
            }
            for v in [b.pixel_offset, b.u_offset, b.w_offset, b.sigma_offset] {
                blocks.extend_from_slice(&v.to_le_bytes());
            }
        }
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let f32x3 = |v: &[[f32; 3]]| {
            v.iter()
                .flatten()
                .flat_map(|x| x.to_le_bytes())
                .collect::<Vec<u8>>()
        };
        let payloads: [Vec<u8>; 13] = [
            self.method.as_bytes().to_vec(),
            self.meta_json.as_bytes().to_vec(),
            f32s(&self.basis),
            blocks,
            self.pixels.iter().flat_map(|x| x.to_le_bytes()).collect(),
            f32s(&self.u),
            f32s(&self.w),
            f32s(&self.sigma),
            f32x3(&self.albedo),
            self.mask.clone(),
            f32x3(&self.normal),
            self.lit.iter().flat_map(|x| x.to_le_bytes()).collect(),
            accuracy_bytes(self.accuracy.as_ref()),
        ];
        let header_size = FIXED + ENTRY * SECTIONS.len();
        let mut offsets = Vec::with_capacity(SECTIONS.len());
        let mut at = align(header_size);
        for p in &payloads {
            offsets.push(at);
            at = align(at + p.len());
        }
        let mut out = vec![0u8; at];
        out[0..8].copy_from_slice(&MAGIC);
        let mut put = |o: usize, b: &[u8]| out[o..o + b.len()].copy_from_slice(b);
        put(8, &VERSION.to_le_bytes());
        put(12, &(header_size as u32).to_le_bytes());
        for (k, v) in [self.width, self.height, self.cube, self.n_global]
            .iter()
            .enumerate()
        {
            put(16 + 4 * k, &v.to_le_bytes());
        }
        let e = &self.error;
        for (k, v) in [
            self.tolerance,
            e.norm_t,
            e.global_loss,
            e.block_loss,
            e.rel_error,
        ]
        .iter()
        .enumerate()
        {
            put(32 + 8 * k, &v.to_le_bytes());
        }
        put(72, &(SECTIONS.len() as u32).to_le_bytes());
        for (k, ((id, _, elem), p)) in SECTIONS.iter().zip(&payloads).enumerate() {
            let o = FIXED + ENTRY * k;
            put(o, &id.to_le_bytes());
            put(o + 4, &elem.to_le_bytes());
            put(o + 8, &(offsets[k] as u64).to_le_bytes());
            put(o + 16, &(p.len() as u64).to_le_bytes());
            put(o + 24, &crc32fast::hash(p).to_le_bytes());
            put(offsets[k], p);
        }
        let crc = crc32fast::hash(&out[..header_size]);
        out[76..80].copy_from_slice(&crc.to_le_bytes());
        out
    }

    /// Parses and validates a serialised model.
    pub fn from_bytes(b: &[u8]) -> Result<Model, ModelError> {
        let len = b.len() as u64;
        let trunc = |section, needed: usize| ModelError::Truncated {
            section,
            needed: needed as u64,
            len,
        };
        if b.len() < 8 {
            return Err(trunc("header", FIXED));
        }
        if b[0..8] != MAGIC {
            return Err(ModelError::BadMagic);
        }
        if b.len() < FIXED {
            return Err(trunc("header", FIXED));
        }
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let u64_at = |o: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[o..o + 8]);
            u64::from_le_bytes(a)
        };
        let f64_at = |o: usize| f64::from_bits(u64_at(o));
        let version = u32_at(8);
        if version != VERSION {
            return Err(ModelError::UnsupportedVersion {
                found: version,
                supported: VERSION,
            });
        }
        let header_size = u32_at(12) as usize;
        let count = u32_at(72) as usize;
        if header_size != FIXED + ENTRY * count {
            return Err(bad(format!(
                "header size {header_size} does not match {count} sections"
            )));
        }
        if b.len() < header_size {
            return Err(trunc("header", header_size));
        }
        let mut head = b[..header_size].to_vec();
        head[76..80].fill(0);
        if crc32fast::hash(&head) != u32_at(76) {
            return Err(ModelError::Checksum { section: "header" });
        }
        let mut found: [Option<&[u8]>; 13] = [None; 13];
        for k in 0..count {
            let o = FIXED + ENTRY * k;
            let (id, elem) = (u32_at(o), u32_at(o + 4));
            let (off, size, crc) = (u64_at(o + 8), u64_at(o + 16), u32_at(o + 24));
            let Some(slot) = SECTIONS.iter().position(|s| s.0 == id) else {
                return Err(bad(format!("unknown section id {id}")));
            };
            let (_, name, want_elem) = SECTIONS[slot];
            if elem != want_elem || size % want_elem as u64 != 0 {
                return Err(bad(format!(
                    "section {name}: {size} bytes of {elem}-byte elements"
                )));
            }
            if off % ALIGN as u64 != 0 || (off as usize) < header_size {
                return Err(bad(format!(
                    "section {name} at misaligned or overlapping offset {off}"
                )));
            }
            let end = off
                .checked_add(size)
                .ok_or_else(|| bad(format!("section {name} size overflows")))?;
            if end > len {
                return Err(ModelError::Truncated {
                    section: name,
                    needed: end,
                    len,
                });
            }
            let data = &b[off as usize..end as usize];
            if crc32fast::hash(data) != crc {
                return Err(ModelError::Checksum { section: name });
            }
            if found[slot].replace(data).is_some() {
                return Err(bad(format!("section {name} appears twice")));
            }
        }
        let get = |slot: usize| {
            found[slot].ok_or_else(|| bad(format!("section {} missing", SECTIONS[slot].1)))
        };
        let text = |slot: usize| -> Result<String, ModelError> {
            String::from_utf8(get(slot)?.to_vec())
                .map_err(|_| bad(format!("section {} is not UTF-8", SECTIONS[slot].1)))
        };
        let f32s = |d: &[u8]| -> Vec<f32> {
            d.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let f32x3 = |d: &[u8]| -> Vec<[f32; 3]> {
            f32s(d)
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect()
        };
        let blocks = get(3)?
            .chunks_exact(BLOCK_RECORD)
            .map(|r| {
                let u = |k: usize| {
                    u32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]])
                };
                let q = |k: usize| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(&r[32 + 8 * k..40 + 8 * k]);
                    u64::from_le_bytes(a)
                };
                Block {
                    x0: u(0),
                    y0: u(1),
                    w: u(2),
                    h: u(3),
                    p: u(4),
                    n: u(5),
                    pixel_offset: q(0),
                    u_offset: q(1),
                    w_offset: q(2),
                    sigma_offset: q(3),
                }
            })
            .collect();
        let model = Model {
            width: u32_at(16),
            height: u32_at(20),
            cube: u32_at(24),
            n_global: u32_at(28),
            tolerance: f64_at(32),
            error: ErrorStats {
                norm_t: f64_at(40),
                global_loss: f64_at(48),
                block_loss: f64_at(56),
                rel_error: f64_at(64),
            },
            method: text(0)?,
            meta_json: text(1)?,
            basis: f32s(get(2)?),
            blocks,
            pixels: get(4)?
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            u: f32s(get(5)?),
            w: f32s(get(6)?),
            sigma: f32s(get(7)?),
            albedo: f32x3(get(8)?),
            mask: get(9)?.to_vec(),
            normal: f32x3(get(10)?),
            lit: get(11)?
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            accuracy: accuracy_from(get(12)?)?,
        };
        model.validate()?;
        Ok(model)
    }

    /// Writes the model atomically: a temporary file beside `path`, synced, then renamed
    /// ([`crate::atomic::write_bytes`]).
    pub fn write(&self, path: &Path) -> Result<(), ModelError> {
        self.validate()?;
        Ok(crate::atomic::write_bytes(path, &self.to_bytes()).map_err(std::io::Error::from)?)
    }

    /// Reads and validates a model file.
    pub fn read(path: &Path) -> Result<Model, ModelError> {
        Model::from_bytes(&std::fs::read(path)?)
    }
}
