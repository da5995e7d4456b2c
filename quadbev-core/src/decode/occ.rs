//! FlashOcc occupancy voxels (`DESIGN.md` section 2, occupancy head).
//!
//! The head gives, per BEV cell, `nz * classes` logits (16 x 18 in the `paper` preset).
//! Channel-to-height, as FlashOcc reshapes its `Linear(2C, 16 * 18)` output: channel
//! `z * classes + class`, i.e. the 18 class logits of height bin 0 first, then those of bin 1,
//! and so on. Each voxel's class is the argmax over its `classes` logits; equal maxima go to the
//! lower class; a `NaN` logit never wins (it counts as `-inf`), and a voxel whose logits are all
//! `NaN` gets class 0 (an occupied class: a broken output is never reported as free space).
//! INT8 views take the argmax of the raw codes, which orders exactly as the dequantized values.
//!
//! Output: one `u8` class per voxel in a caller slice of `rows * cols * nz`, index
//! `(row * cols + col) * nz + z` (row = y, column = x, height innermost: Occ3D's `[x][y][z]`
//! with the two BEV axes in this crate's row-major order). Class `free_class` (17 for Occ3D) is
//! free space; the number of other (occupied) voxels is returned.

use super::{math, HeadView, ViewData};
use crate::error::{check_len, checked_product, Error, Result};

/// Occ3D's height bins.
pub const OCC_HEIGHT_BINS: usize = 16;
/// Occ3D's classes (17 semantic + free).
pub const OCC_CLASSES: usize = 18;
/// Occ3D's free class.
pub const OCC_FREE: u8 = 17;

/// Shape of the occupancy head's channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OccConfig {
    /// Height bins per cell.
    pub nz: usize,
    /// Classes per voxel, free included; at most 256.
    pub classes: usize,
    /// The free class, `< classes`.
    pub free_class: u8,
}

impl Default for OccConfig {
    fn default() -> Self {
        Self {
            nz: OCC_HEIGHT_BINS,
            classes: OCC_CLASSES,
            free_class: OCC_FREE,
        }
    }
}

/// Result summary of an occupancy decode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OccStats {
    /// Voxels whose class is not `free_class`.
    pub occupied: usize,
}

/// Writes the argmax class of every voxel into `voxels` (length `rows * cols * nz`, index
/// `(row * cols + col) * nz + z`). Errors when the channels are not `nz * classes`, the config is
/// invalid or `voxels` has the wrong length.
pub fn decode_occ(logits: &HeadView<'_>, cfg: &OccConfig, voxels: &mut [u8]) -> Result<OccStats> {
    if cfg.nz == 0 {
        return Err(Error::ZeroDimension("occupancy height bins"));
    }
    if cfg.classes == 0 || cfg.classes > 256 {
        return Err(Error::InvalidParameter(
            "occupancy classes must be in 1..=256",
        ));
    }
    if usize::from(cfg.free_class) >= cfg.classes {
        return Err(Error::InvalidParameter("occupancy free class >= classes"));
    }
    let per_cell = checked_product(&[cfg.nz, cfg.classes], "occupancy channels")?;
    logits.expect_channels(per_cell, "occupancy channels must be nz * classes")?;
    let (h, w) = (logits.rows(), logits.cols());
    check_len(
        "occupancy voxels",
        checked_product(&[h, w, cfg.nz], "occupancy voxels")?,
        voxels.len(),
    )?;
    let mut stats = OccStats::default();
    let count = |stats: &mut OccStats, class: u8| {
        if class != cfg.free_class {
            stats.occupied += 1;
        }
    };
    if let Some(codes) = logits.i8_hwc_codes() {
        // Fast path: a cell's nz * classes codes are contiguous, one `classes` run per voxel.
        for (cell, out) in codes
            .chunks_exact(per_cell)
            .zip(voxels.chunks_exact_mut(cfg.nz))
        {
            for (run, v) in cell.chunks_exact(cfg.classes).zip(out.iter_mut()) {
                *v = argmax_codes(run);
                count(&mut stats, *v);
            }
        }
        return Ok(stats);
    }
    let int8 = matches!(logits.data(), ViewData::I8 { .. });
    for (i, v) in voxels.iter_mut().enumerate() {
        let (cell, z) = (i / cfg.nz, i % cfg.nz);
        let (row, col) = (cell / w, cell % w);
        let base = z * cfg.classes;
        let mut best = 0usize;
        if int8 {
            let mut best_q = i8::MIN;
            for k in 0..cfg.classes {
                let q = logits.code(base + k, row, col).unwrap_or(i8::MIN);
                if k == 0 || q > best_q {
                    best_q = q;
                    best = k;
                }
            }
        } else {
            let mut best_v = f32::NEG_INFINITY;
            for k in 0..cfg.classes {
                let x = math::nan_lowest(logits.at(base + k, row, col));
                if k == 0 || x > best_v {
                    best_v = x;
                    best = k;
                }
            }
        }
        // best < classes <= 256.
        *v = u8::try_from(best).unwrap_or(u8::MAX);
        count(&mut stats, *v);
    }
    Ok(stats)
}

/// The occupancy head's output as the decoder reads it: logits, or the class indices of a
/// model whose classifier is fused with its argmax (`ConvArgmax`, role `occ.classes`).
#[derive(Debug, Clone, Copy)]
pub enum OccOutput<'a> {
    /// `nz * classes` logits per cell ([`decode_occ`]).
    Logits(HeadView<'a>),
    /// One class per voxel, index `(row * cols + col) * nz + z` ([`decode_occ_classes`]).
    Classes {
        /// The class indices (`rows * cols * nz`).
        classes: &'a [u8],
        /// Rows (y cells).
        rows: usize,
        /// Columns (x cells).
        cols: usize,
    },
}

impl<'a> OccOutput<'a> {
    /// The class indices of an engine tensor (a `u8` tensor lives in the `i8` arena: the same
    /// bytes), over `rows x cols` cells.
    pub fn classes_of_arena(data: &'a [i8], rows: usize, cols: usize) -> Self {
        OccOutput::Classes {
            classes: bytemuck::cast_slice(data),
            rows,
            cols,
        }
    }

    /// Rows and columns of the grid.
    pub fn grid(&self) -> (usize, usize) {
        match self {
            OccOutput::Logits(v) => (v.rows(), v.cols()),
            OccOutput::Classes { rows, cols, .. } => (*rows, *cols),
        }
    }

    /// The voxels of either form into `voxels`: [`decode_occ`] of logits, the checked copy
    /// [`decode_occ_classes`] of class indices.
    pub fn decode(&self, cfg: &OccConfig, voxels: &mut [u8]) -> Result<OccStats> {
        match self {
            OccOutput::Logits(v) => decode_occ(v, cfg, voxels),
            OccOutput::Classes {
                classes,
                rows,
                cols,
            } => {
                let n = checked_product(&[*rows, *cols, cfg.nz], "occupancy voxels")?;
                check_len("occupancy classes", n, classes.len())?;
                decode_occ_classes(classes, cfg, voxels)
            }
        }
    }
}

/// The voxels of a fused classifier's output (`classes`, one class index per voxel in the
/// order of [`decode_occ`]'s output) copied into `voxels` and counted: the same bytes and
/// stats [`decode_occ`] gives on the logits the classifier did not write. Errors when the
/// lengths differ, the config is invalid or a class is not below `cfg.classes`.
pub fn decode_occ_classes(classes: &[u8], cfg: &OccConfig, voxels: &mut [u8]) -> Result<OccStats> {
    if cfg.nz == 0 {
        return Err(Error::ZeroDimension("occupancy height bins"));
    }
    if usize::from(cfg.free_class) >= cfg.classes {
        return Err(Error::InvalidParameter("occupancy free class >= classes"));
    }
    check_len("occupancy voxels", classes.len(), voxels.len())?;
    if !voxels.len().is_multiple_of(cfg.nz) {
        return Err(Error::InvalidParameter(
            "occupancy voxels not a whole number of cells",
        ));
    }
    let mut stats = OccStats::default();
    for (v, &c) in voxels.iter_mut().zip(classes) {
        if usize::from(c) >= cfg.classes {
            return Err(Error::InvalidParameter(
                "occupancy class index not below the classes",
            ));
        }
        *v = c;
        stats.occupied += usize::from(c != cfg.free_class);
    }
    Ok(stats)
}

/// Index of the first maximum of `run` (at most 256 elements, checked by the caller).
#[inline]
fn argmax_codes(run: &[i8]) -> u8 {
    let mut best = 0usize;
    let mut best_q = i8::MIN;
    for (k, &q) in run.iter().enumerate() {
        if k == 0 || q > best_q {
            best_q = q;
            best = k;
        }
    }
    u8::try_from(best).unwrap_or(u8::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::{Layout, Quant};

    #[test]
    fn planted_voxel_class_comes_back() {
        // 2 x 3 cells, 16 x 18 channels: everything free except two planted voxels.
        let (h, w) = (2, 3);
        let cfg = OccConfig::default();
        let c = cfg.nz * cfg.classes;
        let mut chw = vec![0.0f32; c * h * w];
        let set =
            |d: &mut [f32], ch: usize, r: usize, x: usize, v: f32| d[(ch * h + r) * w + x] = v;
        for r in 0..h {
            for x in 0..w {
                for z in 0..cfg.nz {
                    set(&mut chw, z * 18 + 17, r, x, 2.0);
                }
            }
        }
        // Voxel (row 1, col 2, z 5) is class 4. At (0, 0, 15) class 9 ties with free at 2.0:
        // the tie goes to the lower class, 9.
        set(&mut chw, 5 * 18 + 4, 1, 2, 3.0);
        set(&mut chw, 15 * 18 + 9, 0, 0, 2.0);
        // A NaN on the free channel of (0, 1, 0) hands the voxel to the best finite class (0 here,
        // all others tie at 0.0).
        set(&mut chw, 17, 0, 1, f32::NAN);
        let v = HeadView::f32_chw(&chw, c, h, w).unwrap();
        let mut vox = vec![0xaau8; h * w * 16];
        let s = decode_occ(&v, &cfg, &mut vox).unwrap();
        let idx = |r: usize, x: usize, z: usize| (r * w + x) * 16 + z;
        let mut want = vec![17u8; h * w * 16];
        want[idx(1, 2, 5)] = 4;
        want[idx(0, 0, 15)] = 9;
        want[idx(0, 1, 0)] = 0;
        assert_eq!(vox, want);
        assert_eq!(s.occupied, 3);

        // The same codes as INT8 HWC.
        let quant = Quant {
            scale: 0.5,
            zero_point: 0,
        };
        let mut hwc = vec![0i8; c * h * w];
        for ch in 0..c {
            for r in 0..h {
                for x in 0..w {
                    let f = chw[(ch * h + r) * w + x];
                    // NaN cannot be quantized: use the lowest code, which also never wins.
                    hwc[(r * w + x) * c + ch] = if f.is_nan() { -128 } else { (f / 0.5) as i8 };
                }
            }
        }
        let vi = HeadView::i8_hwc(&hwc, quant, c, h, w).unwrap();
        let mut vox8 = vec![0u8; h * w * 16];
        let s8 = decode_occ(&vi, &cfg, &mut vox8).unwrap();
        assert_eq!(vox8, want);
        assert_eq!(s8, s);
        // The generic paths: INT8 CHW and f32 HWC.
        let mut chw8 = vec![0i8; c * h * w];
        let mut hwcf = vec![0f32; c * h * w];
        for ch in 0..c {
            for r in 0..h {
                for x in 0..w {
                    chw8[(ch * h + r) * w + x] = hwc[(r * w + x) * c + ch];
                    hwcf[(r * w + x) * c + ch] = chw[(ch * h + r) * w + x];
                }
            }
        }
        let a = HeadView::new(ViewData::I8 { data: &chw8, quant }, Layout::Chw, c, h, w).unwrap();
        let b = HeadView::new(ViewData::F32(&hwcf), Layout::Hwc, c, h, w).unwrap();
        for v in [a, b] {
            let mut out = vec![0u8; h * w * 16];
            assert_eq!(decode_occ(&v, &cfg, &mut out).unwrap(), s);
            assert_eq!(out, want);
        }
    }

    #[test]
    fn class_indices_decode_as_the_argmax_of_their_logits() {
        // 2 x 2 cells, nz 3, 4 classes, free 3: logits codes with ties and a planted class.
        let cfg = OccConfig {
            nz: 3,
            classes: 4,
            free_class: 3,
        };
        let (h, w, c) = (2usize, 2usize, 12usize);
        let mut codes = vec![0i8; h * w * c];
        for (i, q) in codes.iter_mut().enumerate() {
            *q = ((i * 37 + 11) % 7) as i8 - 3;
        }
        let quant = Quant {
            scale: 0.25,
            zero_point: -1,
        };
        let logits = HeadView::i8_hwc(&codes, quant, c, h, w).unwrap();
        let mut want = vec![0u8; h * w * cfg.nz];
        let ws = decode_occ(&logits, &cfg, &mut want).unwrap();
        // The classes a fused argmax writes: first maximum of each run of 4 codes.
        let classes: Vec<u8> = codes.chunks(4).map(argmax_codes).collect();
        let out = OccOutput::Classes {
            classes: &classes,
            rows: h,
            cols: w,
        };
        let mut got = vec![0xaau8; want.len()];
        assert_eq!(out.decode(&cfg, &mut got).unwrap(), ws);
        assert_eq!(got, want);
        assert_eq!(out.grid(), (2, 2));
        let mut again = vec![0u8; want.len()];
        assert_eq!(
            OccOutput::Logits(logits).decode(&cfg, &mut again).unwrap(),
            ws
        );
        assert_eq!(again, want);
        // A class index at or above the classes, a short buffer, a wrong grid are errors.
        let mut bad = classes.clone();
        bad[5] = 4;
        assert!(decode_occ_classes(&bad, &cfg, &mut got).is_err());
        assert!(decode_occ_classes(&classes, &cfg, &mut got[1..]).is_err());
        let wrong = OccOutput::Classes {
            classes: &classes,
            rows: 1,
            cols: 2,
        };
        assert!(wrong.decode(&cfg, &mut got).is_err());
    }

    #[test]
    fn all_nan_voxel_is_class_zero_and_bad_inputs_are_errors() {
        let cfg = OccConfig {
            nz: 2,
            classes: 3,
            free_class: 2,
        };
        let d = [f32::NAN; 6];
        let v = HeadView::f32_chw(&d, 6, 1, 1).unwrap();
        let mut vox = [9u8; 2];
        assert_eq!(decode_occ(&v, &cfg, &mut vox).unwrap().occupied, 2);
        assert_eq!(vox, [0, 0]);
        assert!(decode_occ(&v, &cfg, &mut [0u8; 3]).is_err());
        let bad = OccConfig {
            free_class: 3,
            ..cfg
        };
        assert!(decode_occ(&v, &bad, &mut vox).is_err());
        let bad = OccConfig { nz: 3, ..cfg };
        assert!(decode_occ(&v, &bad, &mut vox).is_err());
        let bad = OccConfig { nz: 0, ..cfg };
        assert!(decode_occ(&v, &bad, &mut vox).is_err());
        let bad = OccConfig { classes: 0, ..cfg };
        assert!(decode_occ(&v, &bad, &mut vox).is_err());
    }
}
