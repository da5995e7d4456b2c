//! A reader that turns any byte string into parameters: every read succeeds (zeros once the
//! input is exhausted), so each input decodes to one case.

/// Reads little-endian values off a byte string, zero past its end.
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }

    /// The next byte (0 past the end).
    pub fn u8(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos = self.pos.saturating_add(1);
        b
    }

    /// The next little-endian `u16`.
    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    /// The next little-endian `u32`.
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }

    /// The next `f32` from its bits (any value, `NaN` and infinities included).
    pub fn f32_bits(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }

    /// A value in `lo..=hi` (`lo` when `hi < lo`).
    pub fn in_range(&mut self, lo: usize, hi: usize) -> usize {
        let span = hi.saturating_sub(lo).saturating_add(1);
        lo + (self.u32() as usize) % span.max(1)
    }

    /// Mostly a plausible `f32` in `[lo, hi]`, sometimes any bit pattern (one byte decides).
    pub fn f32_mostly(&mut self, lo: f32, hi: f32) -> f32 {
        if self.u8() < 32 {
            self.f32_bits()
        } else {
            lo + (hi - lo) * (f32::from(self.u16()) / f32::from(u16::MAX))
        }
    }

    /// The bytes not read yet.
    pub fn rest(&self) -> &'a [u8] {
        self.data.get(self.pos..).unwrap_or(&[])
    }
}

/// `len` bytes: `src` repeated (zeros when `src` is empty).
pub fn fill(src: &[u8], len: usize) -> Vec<u8> {
    if src.is_empty() {
        return vec![0; len];
    }
    src.iter().copied().cycle().take(len).collect()
}
