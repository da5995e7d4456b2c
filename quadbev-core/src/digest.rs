//! Digests of head outputs and decoded results, the one definition the firmware and the host
//! both call, so that a firmware run under an emulator is compared with the host engine
//! bit for bit.
//!
//! * [`Fnv64`] / [`fnv1a64`]: FNV-1a 64 (offset basis `0xcbf2_9ce4_8422_2325`, prime
//!   `0x100_0000_01b3`), byte by byte.
//! * [`digest_i8`]: a tensor's bytes (an `i8` is hashed as its two's-complement byte).
//! * [`digest_boxes`], [`digest_lanes`]: decoded results field by field in a fixed order, every
//!   integer as little-endian `u64`, every `f32` as its little-endian bit pattern, so the digest
//!   does not depend on the target's struct layout or `usize` width.
//!
//! The frame loop that digests and decodes the heads that ran is
//! [`crate::decode::frame::FrameDecoder`].

use crate::decode::det::Box3d;
use crate::decode::lane::Lane;

/// FNV-1a 64 offset basis.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
/// FNV-1a 64 prime.
pub const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// An FNV-1a 64 hasher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fnv64(u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv64 {
    /// A hasher at the offset basis.
    pub const fn new() -> Self {
        Self(FNV_OFFSET)
    }

    /// Hashes `bytes` in order.
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    /// Hashes `codes` as their two's-complement bytes.
    pub fn write_i8(&mut self, codes: &[i8]) {
        for &c in codes {
            self.write(&[c as u8]);
        }
    }

    /// Hashes `v` as 8 little-endian bytes.
    pub fn write_u64(&mut self, v: u64) {
        self.write(&v.to_le_bytes());
    }

    /// Hashes a `usize` as a little-endian `u64` (the same on 32- and 64-bit targets).
    pub fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }

    /// Hashes the little-endian bit pattern of `v`.
    pub fn write_f32(&mut self, v: f32) {
        self.write(&v.to_bits().to_le_bytes());
    }

    /// The digest so far.
    pub const fn finish(&self) -> u64 {
        self.0
    }
}

/// FNV-1a 64 of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = Fnv64::new();
    h.write(bytes);
    h.finish()
}

/// FNV-1a 64 of a tensor's bytes.
pub fn digest_i8(codes: &[i8]) -> u64 {
    let mut h = Fnv64::new();
    h.write_i8(codes);
    h.finish()
}

/// Digest of decoded boxes: the count, then per box class, score, centre, size, yaw,
/// velocity and cell.
pub fn digest_boxes(boxes: &[Box3d]) -> u64 {
    let mut h = Fnv64::new();
    h.write_usize(boxes.len());
    for b in boxes {
        h.write(&[b.class]);
        h.write_f32(b.score);
        for v in b.center.iter().chain(&b.size) {
            h.write_f32(*v);
        }
        h.write_f32(b.yaw);
        for v in &b.velocity {
            h.write_f32(*v);
        }
        h.write_usize(b.cell);
    }
    h.finish()
}

/// Digest of decoded lanes: the count, then per lane class, cells, truncation flag, point
/// count and the points' `x, y`.
pub fn digest_lanes<const P: usize>(lanes: &[Lane<P>]) -> u64 {
    let mut h = Fnv64::new();
    h.write_usize(lanes.len());
    for l in lanes {
        h.write(&[l.class, u8::from(l.truncated)]);
        h.write_usize(l.cells);
        h.write_usize(l.points.len());
        for p in &l.points {
            h.write_f32(p[0]);
            h.write_f32(p[1]);
        }
    }
    h.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_known_values() {
        // The published FNV-1a 64 test vectors.
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
        assert_eq!(digest_i8(&[b'a' as i8]), fnv1a64(b"a"));
        let mut h = Fnv64::new();
        h.write(b"foo");
        h.write(b"bar");
        assert_eq!(h.finish(), fnv1a64(b"foobar"));
    }

    #[test]
    fn box_digest_sees_every_field() {
        let b = Box3d {
            class: 2,
            score: 0.5,
            center: [1.0, 2.0, 3.0],
            size: [4.0, 5.0, 6.0],
            yaw: 0.25,
            velocity: [0.5, -0.5],
            cell: 7,
        };
        let d = digest_boxes(&[b]);
        let mut c = b;
        c.velocity[1] = -0.25;
        assert_ne!(digest_boxes(&[c]), d);
        let mut c = b;
        c.cell = 8;
        assert_ne!(digest_boxes(&[c]), d);
        assert_ne!(digest_boxes(&[b, b]), d);
        assert_ne!(digest_boxes(&[]), d);
        // By hand: count, class byte, then the f32 fields and the cell.
        let mut h = Fnv64::new();
        h.write(&1u64.to_le_bytes());
        h.write(&[2]);
        for v in [0.5f32, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.25, 0.5, -0.5] {
            h.write(&v.to_bits().to_le_bytes());
        }
        h.write(&7u64.to_le_bytes());
        assert_eq!(h.finish(), d);
    }
}
