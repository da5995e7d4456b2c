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
//! * [`decode_det_groups`]: the detection decode of a one-heatmap head in NMS groups of
//!   consecutive classes, with the group heatmaps gathered into a caller buffer (the firmware
//!   and the host call this same function, so both decode the same way).

use heapless::Vec;

use crate::decode::det::{self, Box3d, DetConfig, DetStats, DetTask};
use crate::decode::lane::Lane;
use crate::decode::{BevGrid, HeadView, Layout, ViewData};
use crate::error::{Error, Result};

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

/// A detection NMS group: consecutive heatmap classes sharing one circle-NMS radius.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetGroup {
    /// First class of the group.
    pub first_class: u8,
    /// Number of classes.
    pub classes: usize,
    /// Circle-NMS radius value (compared with the squared centre distance).
    pub nms_radius: f32,
}

/// Most NMS groups [`decode_det_groups`] takes.
pub const MAX_DET_GROUPS: usize = 8;

/// Decodes the boxes of `all` (an INT8 HWC heatmap of every class and the shared regression
/// maps; its `first_class` and `nms_radius` are ignored) in `groups`, which must cover the
/// heatmap's classes in order, each group one after the other. Each group's heatmap channels
/// are gathered into `scratch` (at least the heatmap's length), then
/// [`det::decode_boxes`] runs over all groups into `out`.
pub fn decode_det_groups<const K: usize, const N: usize>(
    all: &DetTask<'_>,
    groups: &[DetGroup],
    scratch: &mut [i8],
    grid: &BevGrid,
    cfg: &DetConfig,
    out: &mut Vec<Box3d, N>,
) -> Result<DetStats> {
    let hm = &all.heatmap;
    let (c, h, w) = (hm.channels(), hm.rows(), hm.cols());
    let (codes, quant) = match (hm.data(), hm.layout()) {
        (ViewData::I8 { data, quant }, Layout::Hwc) => (data, quant),
        _ => {
            return Err(Error::InvalidParameter(
                "det groups need an INT8 HWC heatmap",
            ))
        }
    };
    if groups.is_empty() || groups.len() > MAX_DET_GROUPS {
        return Err(Error::InvalidParameter("det group count not in 1..=8"));
    }
    let mut next = 0usize;
    for g in groups {
        if usize::from(g.first_class) != next || g.classes == 0 {
            return Err(Error::InvalidParameter(
                "det groups must cover the classes in order",
            ));
        }
        next = next
            .checked_add(g.classes)
            .ok_or(Error::SizeOverflow("det groups"))?;
    }
    if next != c {
        return Err(Error::InvalidParameter(
            "det groups do not cover the heatmap's classes",
        ));
    }
    if scratch.len() < codes.len() {
        return Err(Error::BufferLength {
            what: "det group scratch",
            expected: codes.len(),
            actual: scratch.len(),
        });
    }
    let pixels = h.checked_mul(w).ok_or(Error::SizeOverflow("det grid"))?;
    // Gather: group g's channels, HWC over `g.classes` channels, one group after the other.
    let mut at = 0usize;
    for g in groups {
        let first = usize::from(g.first_class);
        for (p, px) in codes.chunks_exact(c).enumerate().take(pixels) {
            let dst = at + p * g.classes;
            scratch[dst..dst + g.classes].copy_from_slice(&px[first..first + g.classes]);
        }
        at += pixels * g.classes;
    }
    let mut tasks: Vec<DetTask<'_>, MAX_DET_GROUPS> = Vec::new();
    let mut rest: &[i8] = &scratch[..codes.len()];
    for g in groups {
        let (mine, tail) = rest.split_at(pixels * g.classes);
        rest = tail;
        let task = DetTask {
            heatmap: HeadView::i8_hwc(mine, quant, g.classes, h, w)?,
            first_class: g.first_class,
            nms_radius: g.nms_radius,
            ..*all
        };
        tasks
            .push(task)
            .map_err(|_| Error::InvalidParameter("det group count"))?;
    }
    det::decode_boxes::<K, N>(&tasks, grid, cfg, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::Quant;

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

    /// One group over all classes gives the same boxes as the plain decoder; two groups
    /// differ from one only by their NMS (a class-1 peak next to a class-0 one survives).
    #[test]
    fn groups_match_the_plain_decoder() {
        let (h, w, c) = (6usize, 6usize, 2usize);
        let q = Quant {
            scale: 0.1,
            zero_point: 0,
        };
        let mut hm = [-100i8; 72];
        hm[(2 * w + 2) * c] = 50; // class 0 at (2, 2)
        hm[(2 * w + 3) * c + 1] = 40; // class 1 at (2, 3), 1 cell away
        let zeros = [0i8; 36 * 3];
        let view = |d: &'static [i8], k| HeadView::i8_hwc(d, q, k, h, w).unwrap();
        let hm: &'static [i8] = Box::leak(Box::new(hm));
        let zeros: &'static [i8] = Box::leak(Box::new(zeros));
        let all = DetTask {
            heatmap: view(hm, 2),
            reg: view(&zeros[..72], 2),
            height: view(&zeros[..36], 1),
            dim: view(&zeros[..108], 3),
            rot: view(&zeros[..72], 2),
            vel: view(&zeros[..72], 2),
            first_class: 0,
            nms_radius: 4.0,
        };
        let grid = BevGrid {
            x_min: 0.0,
            y_min: 0.0,
            cell: 1.0,
        };
        let cfg = DetConfig::default();
        let mut scratch = [0i8; 72];
        let mut one: Vec<Box3d, 16> = Vec::new();
        let g1 = [DetGroup {
            first_class: 0,
            classes: 2,
            nms_radius: 4.0,
        }];
        decode_det_groups::<16, 16>(&all, &g1, &mut scratch, &grid, &cfg, &mut one).unwrap();
        let mut plain: Vec<Box3d, 16> = Vec::new();
        det::decode_boxes::<16, 16>(&[all], &grid, &cfg, &mut plain).unwrap();
        assert_eq!(one, plain);
        assert_eq!(one.len(), 1, "one group: the class-1 box is suppressed");
        let g2 = [
            DetGroup {
                first_class: 0,
                classes: 1,
                nms_radius: 4.0,
            },
            DetGroup {
                first_class: 1,
                classes: 1,
                nms_radius: 4.0,
            },
        ];
        let mut two: Vec<Box3d, 16> = Vec::new();
        decode_det_groups::<16, 16>(&all, &g2, &mut scratch, &grid, &cfg, &mut two).unwrap();
        assert_eq!(two.len(), 2);
        assert_eq!((two[0].class, two[1].class), (0, 1));
        assert_eq!(two[1].cell, 2 * w + 3);
        // Groups that do not tile the classes are errors.
        let bad = [g2[1]];
        assert!(
            decode_det_groups::<16, 16>(&all, &bad, &mut scratch, &grid, &cfg, &mut two).is_err()
        );
        assert!(
            decode_det_groups::<16, 16>(&all, &g1, &mut [0; 10], &grid, &cfg, &mut two).is_err()
        );
    }
}
