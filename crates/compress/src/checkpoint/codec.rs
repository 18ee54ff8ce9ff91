//! The checkpoint's file format: a sealed payload (magic, kind, length, CRC32) and the
//! little-endian encoder and bounds-checked decoder of its contents.

use faer::Mat;

use crate::tile::Rect;

/// Magic of every checkpoint file.
const MAGIC: [u8; 8] = *b"RLCKPT\0\x01";

/// Magic, kind, reserved word, payload length, payload, then a CRC32 of all that.
pub(super) fn seal(kind: u32, payload: Vec<u8>) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 28);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

pub(super) fn open_payload(bytes: &[u8], kind: u32) -> Result<&[u8], String> {
    if bytes.len() < 28 {
        return Err(format!("{} bytes: shorter than a header", bytes.len()));
    }
    if bytes[..8] != MAGIC {
        return Err("bad magic".into());
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if crc32fast::hash(body) != crc {
        return Err("checksum mismatch".into());
    }
    let word = |at: usize| u32::from_le_bytes([body[at], body[at + 1], body[at + 2], body[at + 3]]);
    if word(8) != kind {
        return Err(format!("kind {} where {kind} was expected", word(8)));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&body[16..24]);
    if u64::from_le_bytes(len) != (body.len() - 24) as u64 {
        return Err("payload length does not match the file".into());
    }
    Ok(&body[24..])
}

/// Little-endian encoder.
#[derive(Default)]
pub(super) struct Enc(pub(super) Vec<u8>);

impl Enc {
    pub(super) fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    pub(super) fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    pub(super) fn opt_f64(&mut self, v: Option<f64>) {
        self.u32(u32::from(v.is_some()));
        self.f64(v.unwrap_or(0.0));
    }
    pub(super) fn u32s(&mut self, v: &[u32]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.u32(x));
    }
    pub(super) fn f32s(&mut self, v: &[f32]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.u32(x.to_bits()));
    }
    pub(super) fn f64s(&mut self, v: &[f64]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.f64(x));
    }
    pub(super) fn rect(&mut self, r: Rect) {
        [r.x0, r.y0, r.w, r.h].iter().for_each(|&x| self.u32(x));
    }
    /// A matrix of f32 values held in f64 (debug builds check that none is rounded).
    pub(super) fn mat32(&mut self, m: &Mat<f64>) {
        self.usize(m.nrows());
        self.usize(m.ncols());
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                let x = m[(i, j)];
                debug_assert_eq!(x as f32 as f64, x, "an entry is not an f32 value");
                self.u32((x as f32).to_bits());
            }
        }
    }
    pub(super) fn history(&mut self, h: &[[usize; 2]]) {
        self.usize(h.len());
        for &[a, b] in h {
            self.usize(a);
            self.usize(b);
        }
    }
    pub(super) fn mat(&mut self, m: faer::MatRef<'_, f64>) {
        self.usize(m.nrows());
        self.usize(m.ncols());
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                self.f64(m[(i, j)]);
            }
        }
    }
}

/// Bounds-checked little-endian decoder.
pub(super) struct Dec<'a> {
    pub(super) buf: &'a [u8],
    pub(super) pos: usize,
}

impl Dec<'_> {
    pub(super) fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| format!("truncated at byte {}", self.pos))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    pub(super) fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    pub(super) fn u64(&mut self) -> Result<u64, String> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(a))
    }
    pub(super) fn usize(&mut self) -> Result<usize, String> {
        usize::try_from(self.u64()?).map_err(|e| e.to_string())
    }
    pub(super) fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64()?))
    }
    pub(super) fn opt_f64(&mut self) -> Result<Option<f64>, String> {
        let some = self.u32()?;
        let v = self.f64()?;
        Ok((some != 0).then_some(v))
    }
    /// A length that `elem`-byte elements must fit in the remaining bytes.
    pub(super) fn len(&mut self, elem: usize) -> Result<usize, String> {
        let n = self.usize()?;
        if n.saturating_mul(elem) > self.buf.len() - self.pos {
            return Err(format!("length {n} at byte {} exceeds the file", self.pos));
        }
        Ok(n)
    }
    pub(super) fn u32s(&mut self) -> Result<Vec<u32>, String> {
        let n = self.len(4)?;
        (0..n).map(|_| self.u32()).collect()
    }
    pub(super) fn f32s(&mut self) -> Result<Vec<f32>, String> {
        let n = self.len(4)?;
        (0..n).map(|_| self.u32().map(f32::from_bits)).collect()
    }
    pub(super) fn f64s(&mut self) -> Result<Vec<f64>, String> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    pub(super) fn rect(&mut self) -> Result<Rect, String> {
        Ok(Rect {
            x0: self.u32()?,
            y0: self.u32()?,
            w: self.u32()?,
            h: self.u32()?,
        })
    }
    /// A matrix's shape, checked to fit the remaining bytes at `elem` bytes per entry.
    pub(super) fn shape(&mut self, elem: usize) -> Result<(usize, usize, usize), String> {
        let r = self.usize()?;
        let c = self.usize()?;
        let n = r.checked_mul(c).ok_or("matrix size overflows")?;
        if n.saturating_mul(elem) > self.buf.len() - self.pos {
            return Err(format!("{r}×{c} matrix exceeds the file"));
        }
        Ok((r, c, n))
    }
    pub(super) fn mat32(&mut self) -> Result<Mat<f64>, String> {
        let (r, c, n) = self.shape(4)?;
        let data: Vec<f32> = (0..n)
            .map(|_| self.u32().map(f32::from_bits))
            .collect::<Result<_, _>>()?;
        Ok(Mat::from_fn(r, c, |i, j| data[j * r + i] as f64))
    }
    pub(super) fn history(&mut self) -> Result<Vec<[usize; 2]>, String> {
        let k = self.len(16)?;
        (0..k).map(|_| Ok([self.usize()?, self.usize()?])).collect()
    }
    pub(super) fn mat(&mut self) -> Result<Mat<f64>, String> {
        let (r, c, n) = self.shape(8)?;
        let data: Vec<f64> = (0..n).map(|_| self.f64()).collect::<Result<_, _>>()?;
        Ok(Mat::from_fn(r, c, |i, j| data[j * r + i]))
    }
}

pub(super) fn ensure(ok: bool, what: &str) -> Result<(), String> {
    if ok { Ok(()) } else { Err(what.to_string()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sealed_files_reject_every_truncation_and_bit_flip() {
        let mut e = Enc::default();
        e.f64s(&[1.5, -0.0, f64::MIN_POSITIVE]);
        let bytes = seal(2, e.0.clone());
        assert_eq!(open_payload(&bytes, 2).unwrap(), &e.0[..]);
        assert!(open_payload(&bytes, 1).is_err());
        for cut in 0..bytes.len() {
            assert!(open_payload(&bytes[..cut], 2).is_err(), "cut at {cut}");
        }
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(open_payload(&b, 2).is_err(), "bit {bit}");
        }
    }

    #[test]
    fn decoder_refuses_lengths_past_the_end() {
        let mut e = Enc::default();
        e.u64(u64::MAX / 2);
        let mut d = Dec { buf: &e.0, pos: 0 };
        assert!(d.f64s().is_err());
        let mut e = Enc::default();
        e.usize(3);
        e.usize(1 << 40);
        let mut d = Dec { buf: &e.0, pos: 0 };
        assert!(d.mat().is_err());
    }
}
