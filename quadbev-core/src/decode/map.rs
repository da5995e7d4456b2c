//! BEVFusion map segmentation masks (`DESIGN.md` section 2, map head).
//!
//! The head gives one logit channel per map class over its grid (200 x 200 at 0.5 m in the
//! `paper` preset), in the order of [`MAP_CLASSES`]. Classes are multi-label: each has its own
//! sigmoid, and a cell belongs to class `k` when `sigmoid(logit_k) >= 0.5`, which is exactly
//! `logit_k >= 0` (`-0.0` included). No sigmoid is computed: float views compare the logit,
//! INT8 views compare the raw code with the zero point (`q >= zero_point`, because
//! `(q - zp) * scale >= 0` for a positive scale; see [`HeadView::at_least`]). A `NaN` logit is
//! not in the class.
//!
//! Output: one `u8` per cell in row-major order (`mask[row * w + col]`), bit `k` set when the
//! cell is in class `k` (up to 8 classes, so the six BEVFusion classes fit one byte per cell:
//! 40 kB for 200 x 200 instead of 240 kB for one byte per class). Per-class cell counts are
//! returned. The validation metric (map IoU per class at threshold 0.5, `DESIGN.md` section 6)
//! reads these masks directly.

use super::{Cut, HeadView};
use crate::error::{check_len, checked_product, Error, Result};

/// The BEVFusion map classes, in channel order (bit `k` of a mask byte is class `k`).
pub const MAP_CLASSES: [&str; 6] = [
    "drivable_area",
    "ped_crossing",
    "walkway",
    "stop_line",
    "carpark_area",
    "divider",
];

/// Largest class count a one-byte-per-cell mask holds.
pub const MAX_MAP_CLASSES: usize = 8;

/// Per-class cell counts of a decoded map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MapStats {
    /// Number of classes decoded (the head's channels).
    pub classes: usize,
    /// `counts[k]`: cells in class `k` (0 for `k >= classes`).
    pub counts: [usize; MAX_MAP_CLASSES],
}

/// Thresholds every class of `logits` at `logit >= 0` into `mask` (`rows * cols` bytes, bit `k`
/// = class `k`). Errors when the head has more than [`MAX_MAP_CLASSES`] channels or `mask` has
/// the wrong length.
pub fn decode_map(logits: &HeadView<'_>, mask: &mut [u8]) -> Result<MapStats> {
    let (c, h, w) = (logits.channels(), logits.rows(), logits.cols());
    if c > MAX_MAP_CLASSES {
        return Err(Error::InvalidParameter("map head has more than 8 classes"));
    }
    check_len(
        "map mask",
        checked_product(&[h, w], "map mask")?,
        mask.len(),
    )?;
    let cut = logits.at_least(0.0);
    let mut stats = MapStats {
        classes: c,
        ..MapStats::default()
    };
    // Fast paths over contiguous memory for the two usual layouts; the generic path below
    // serves the others. All three give the same masks (tested).
    match (cut, logits.i8_hwc_codes(), logits.f32_chw_values()) {
        (Cut::I8(first), Some(codes), _) => {
            for (m, cell) in mask.iter_mut().zip(codes.chunks_exact(c)) {
                let mut bits = 0u8;
                for (k, (&q, count)) in cell.iter().zip(stats.counts.iter_mut()).enumerate() {
                    if i16::from(q) >= first {
                        bits |= 1 << k;
                        *count += 1;
                    }
                }
                *m = bits;
            }
        }
        (Cut::F32(t), _, Some(values)) => {
            mask.fill(0);
            let plane = mask.len();
            for (k, (p, count)) in values
                .chunks_exact(plane)
                .zip(stats.counts.iter_mut())
                .enumerate()
            {
                for (m, &v) in mask.iter_mut().zip(p) {
                    if v >= t {
                        *m |= 1 << k;
                        *count += 1;
                    }
                }
            }
        }
        _ => {
            for (cell, m) in mask.iter_mut().enumerate() {
                let (row, col) = (cell / w, cell % w);
                let mut bits = 0u8;
                for (k, count) in stats.counts.iter_mut().enumerate().take(c) {
                    if logits.passes(cut, k, row, col) {
                        bits |= 1 << k;
                        *count += 1;
                    }
                }
                *m = bits;
            }
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::{Layout, Quant, ViewData};

    #[test]
    fn planted_logits_give_expected_masks() {
        let (c, h, w) = (6, 4, 5);
        let mut logits = [-1.0f32; 120];
        // Class k positive on cells where (row + col + k) % 3 == 0; class 3 also at exactly 0.
        let mut want = [0u8; 20];
        let mut counts = [0usize; 8];
        let idx = |k: usize, r: usize, x: usize| (k * h + r) * w + x;
        for (k, count) in counts.iter_mut().enumerate().take(c) {
            for r in 0..h {
                for x in 0..w {
                    if (r + x + k) % 3 == 0 {
                        logits[idx(k, r, x)] = 0.5 + k as f32;
                        want[r * w + x] |= 1 << k;
                        *count += 1;
                    }
                }
            }
        }
        logits[idx(3, 0, 1)] = 0.0; // (0 + 1 + 3) % 3 != 0: planted boundary value.
        want[1] |= 1 << 3;
        counts[3] += 1;
        logits[idx(2, 1, 1)] = -0.0; // (1 + 1 + 2) % 3 != 0: -0.0 is >= 0 too.
        want[w + 1] |= 1 << 2;
        counts[2] += 1;
        logits[idx(0, 3, 0)] = f32::NAN; // (3 + 0 + 0) % 3 == 0: NaN clears it.
        want[3 * w] &= !1;
        counts[0] -= 1;
        let v = HeadView::f32_chw(&logits, c, h, w).unwrap();
        let mut mask = [0xffu8; 20];
        let s = decode_map(&v, &mut mask).unwrap();
        assert_eq!(mask, want);
        assert_eq!(s.counts, counts);
        assert_eq!(s.classes, 6);
    }

    #[test]
    fn int8_hwc_equals_f32_chw_of_the_same_codes() {
        let (c, h, w) = (6, 7, 9);
        let quant = Quant {
            scale: 0.05,
            zero_point: -9,
        };
        let mut hwc = [0i8; 378];
        let mut chw = [0f32; 378];
        let mut seed = 12345u32;
        for r in 0..h {
            for x in 0..w {
                for k in 0..c {
                    seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    let q = (seed >> 24) as u8 as i8;
                    hwc[(r * w + x) * c + k] = q;
                    chw[(k * h + r) * w + x] = quant.dequantize(q);
                }
            }
        }
        let vi = HeadView::i8_hwc(&hwc, quant, c, h, w).unwrap();
        let vf = HeadView::f32_chw(&chw, c, h, w).unwrap();
        let (mut mi, mut mf) = ([0u8; 63], [0u8; 63]);
        let si = decode_map(&vi, &mut mi).unwrap();
        let sf = decode_map(&vf, &mut mf).unwrap();
        assert_eq!(mi, mf);
        assert_eq!(si, sf);
        // The generic path (INT8 CHW, f32 HWC) agrees with both fast paths.
        let mut chw8 = [0i8; 378];
        let mut hwcf = [0f32; 378];
        for r in 0..h {
            for x in 0..w {
                for k in 0..c {
                    chw8[(k * h + r) * w + x] = hwc[(r * w + x) * c + k];
                    hwcf[(r * w + x) * c + k] = chw[(k * h + r) * w + x];
                }
            }
        }
        let v8 = HeadView::new(ViewData::I8 { data: &chw8, quant }, Layout::Chw, c, h, w).unwrap();
        let vf = HeadView::new(ViewData::F32(&hwcf), Layout::Hwc, c, h, w).unwrap();
        for v in [v8, vf] {
            let mut m = [0u8; 63];
            assert_eq!(decode_map(&v, &mut m).unwrap(), si);
            assert_eq!(m, mi);
        }
        // And both equal the definition q >= zero point.
        for r in 0..h {
            for x in 0..w {
                for k in 0..c {
                    let on = i32::from(hwc[(r * w + x) * c + k]) >= quant.zero_point;
                    assert_eq!(mi[r * w + x] >> k & 1 == 1, on);
                }
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let d = [0.0f32; 9 * 4];
        let v = HeadView::f32_chw(&d, 9, 2, 2).unwrap();
        assert!(decode_map(&v, &mut [0u8; 4]).is_err());
        let v = HeadView::f32_chw(&d, 6, 3, 2).unwrap();
        assert!(matches!(
            decode_map(&v, &mut [0u8; 5]),
            Err(Error::BufferLength { .. })
        ));
    }
}
