//! The host's pooling tables in the layout of the core's int8 kernel
//! ([`quadbev_core::bev::pool`]): compact widths (depth u32, feature u16, interval start u32,
//! length u16, cell u16; no per-point `ranks_bev`, the interval cells carry it) and
//! `ranks_depth` re-indexed for the NHWC depth tensor `[N][H][W][D]` the depth softmax writes.
//!
//! The host builder indexes depth as `[N][D][H][W]`: `n * D * H * W + d * H * W + pixel`, with
//! `pixel = h * W + w`. The core expects `((n * H * W) + pixel) * D + d`, i.e.
//! `ranks_feat * D + d`. [`CoreTables::to_le_bytes`] gives the five arrays as a blob stores
//! them, little-endian, one after the other.

use quadbev_core::bev::pool::MAX_RUN;
use quadbev_core::bev::{PoolShape, PoolTablesRef, ValidPoolTables};

use crate::bev::tables::PoolTables;
use crate::{Error, Result};

/// Owned tables in the core's widths and depth layout; [`CoreTables::as_ref`] lends them to the
/// core as [`PoolTablesRef`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CoreTables {
    /// The geometry the tables index into.
    pub shape: PoolShape,
    /// Per point: index into the `[N][H][W][D]` depth tensor.
    pub ranks_depth: Vec<u32>,
    /// Per point: feature pixel `(n * H + h) * W + w`.
    pub ranks_feat: Vec<u16>,
    /// Per interval: first point.
    pub interval_starts: Vec<u32>,
    /// Per interval: number of points.
    pub interval_lens: Vec<u16>,
    /// Per interval: BEV cell `y * nx + x`.
    pub interval_cells: Vec<u16>,
}

fn narrow<T: TryFrom<u64>>(v: u64, what: &str) -> Result<T> {
    T::try_from(v).map_err(|_| {
        Error::invalid(format!(
            "pool tables: {what} {v} does not fit the core's width"
        ))
    })
}

impl PoolTables {
    /// Converts to the core's layout (module doc). Errors when the tables are inconsistent or a
    /// value does not fit the core's widths (more than 65,536 feature pixels or BEV cells, an
    /// interval longer than [`MAX_RUN`], a depth index past `u32`).
    pub fn to_core_layout(&self) -> Result<CoreTables> {
        self.validate()?;
        let hw = (self.feat_h * self.feat_w) as u64;
        let d = self.depth_bins as u64;
        let mut ranks_depth = Vec::with_capacity(self.kept_points());
        let mut ranks_feat = Vec::with_capacity(self.kept_points());
        for (&rd, &rf) in self.ranks_depth.iter().zip(&self.ranks_feat) {
            let rd = rd as u64;
            // validate(): rf is the pixel of rd, so rf = n * H * W + pixel.
            let bin = (rd / hw) % d;
            let core = (rf as u64)
                .checked_mul(d)
                .and_then(|v| v.checked_add(bin))
                .unwrap_or(u64::MAX);
            ranks_depth.push(narrow::<u32>(core, "NHWC depth index")?);
            ranks_feat.push(narrow::<u16>(rf as u64, "ranks_feat")?);
        }
        let mut interval_starts = Vec::with_capacity(self.intervals.len());
        let mut interval_lens = Vec::with_capacity(self.intervals.len());
        let mut interval_cells = Vec::with_capacity(self.intervals.len());
        for iv in &self.intervals {
            if iv.len as usize > MAX_RUN {
                return Err(Error::invalid(format!(
                    "pool tables: interval of {} points exceeds the exact i32 run {MAX_RUN}",
                    iv.len
                )));
            }
            interval_starts.push(iv.start);
            interval_lens.push(narrow::<u16>(iv.len as u64, "interval length")?);
            interval_cells.push(narrow::<u16>(iv.cell as u64, "cell")?);
        }
        let t = CoreTables {
            shape: PoolShape {
                cameras: self.cameras,
                depth_bins: self.depth_bins,
                feat_h: self.feat_h,
                feat_w: self.feat_w,
                nx: self.nx,
                ny: self.ny,
            },
            ranks_depth,
            ranks_feat,
            interval_starts,
            interval_lens,
            interval_cells,
        };
        t.validate()?;
        Ok(t)
    }
}

impl CoreTables {
    /// The tables as the core's borrowed type.
    pub fn as_ref(&self) -> PoolTablesRef<'_> {
        PoolTablesRef {
            ranks_depth: &self.ranks_depth,
            ranks_feat: &self.ranks_feat,
            interval_starts: &self.interval_starts,
            interval_lens: &self.interval_lens,
            interval_cells: &self.interval_cells,
        }
    }

    /// The core's load-time validation of these tables.
    pub fn validate(&self) -> Result<ValidPoolTables<'_>> {
        Ok(self.as_ref().validate(self.shape)?)
    }

    /// Bytes of the five arrays.
    pub fn byte_len(&self) -> usize {
        4 * self.ranks_depth.len()
            + 2 * self.ranks_feat.len()
            + 4 * self.interval_starts.len()
            + 2 * self.interval_lens.len()
            + 2 * self.interval_cells.len()
    }

    /// The arrays as a blob stores them: `ranks_depth`, `ranks_feat`, starts, lengths, cells,
    /// each little-endian, concatenated in that order (the u32 arrays first, so a 4-aligned
    /// start keeps both of them aligned).
    pub fn to_le_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.byte_len());
        for v in &self.ranks_depth {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in &self.interval_starts {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for a in [&self.ranks_feat, &self.interval_lens, &self.interval_cells] {
            for v in a {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bev::grid::{BevGrid, DepthBins};
    use crate::bev::pool::bev_pool;
    use crate::bev::tables::build_pool_tables;
    use crate::rig::Rig;
    use quadbev_core::bev::pool::{self as core_pool, BevPoolParams};
    use quadbev_core::kernels::portable;
    use quadbev_rng::SplitMix64;

    fn tiny_tables() -> PoolTables {
        let depth = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let grid = BevGrid {
            x_min: -51.2,
            x_max: 51.2,
            y_min: -51.2,
            y_max: 51.2,
            z_min: -5.0,
            z_max: 3.0,
            cell: 3.2,
        };
        build_pool_tables(&Rig::nuscenes_like(176, 64), &depth, &grid, 4, 11).unwrap()
    }

    #[test]
    fn depth_index_is_reindexed_to_nhwc() {
        let t = tiny_tables();
        let c = t.to_core_layout().unwrap();
        let (d, hw) = (t.depth_bins, t.feat_h * t.feat_w);
        assert_eq!(c.ranks_depth.len(), t.kept_points());
        for k in 0..t.kept_points() {
            let host = t.ranks_depth[k] as usize;
            let (n, bin, pix) = (host / (d * hw), host / hw % d, host % hw);
            assert_eq!(c.ranks_depth[k] as usize, ((n * hw) + pix) * d + bin);
            assert_eq!(c.ranks_feat[k] as usize, n * hw + pix);
        }
        let v = c.validate().unwrap();
        assert_eq!(v.intervals(), t.intervals.len());
        // 6 bytes per point (no ranks_bev), 8 per interval.
        assert_eq!(c.byte_len(), 6 * t.kept_points() + 8 * t.intervals.len());
        let bytes = c.to_le_bytes();
        assert_eq!(bytes.len(), c.byte_len());
        assert_eq!(bytes[..4], c.ranks_depth[0].to_le_bytes());
    }

    #[test]
    fn values_that_do_not_fit_are_errors() {
        let mut t = tiny_tables();
        t.intervals[0].len = MAX_RUN as u32 + 1;
        assert!(t.to_core_layout().is_err());
        let mut t = tiny_tables();
        t.nx = 100_000; // cells beyond u16 are fine for the host, not for the core
        t.ranks_bev.iter_mut().for_each(|b| *b *= 3000);
        t.intervals.iter_mut().for_each(|i| i.cell *= 3000);
        assert!(t.validate().is_ok());
        assert!(t.to_core_layout().is_err());
    }

    /// The int8 kernel on the default tiny rig's real tables against the host f32 pooling of
    /// the dequantized inputs, quantized to the output grid: within 1 LSB everywhere.
    #[test]
    fn int8_kernel_matches_host_f32_pool_on_tiny_rig() {
        let t = tiny_tables();
        let core = t.to_core_layout().unwrap();
        let valid = core.validate().unwrap();
        let (n, d, h, w) = (t.cameras, t.depth_bins, t.feat_h, t.feat_w);
        let (hw, ch, cells) = (h * w, 8usize, t.nx * t.ny);
        let mut rng = SplitMix64::new(5);
        let mut q = || (rng.next_u64() >> 56) as u8 as i8;
        let depth_q: Vec<i8> = (0..n * hw * d).map(|_| q()).collect(); // [N][H][W][D]
        let feat_q: Vec<i8> = (0..n * hw * ch).map(|_| q()).collect(); // [N][H][W][C]
        let (sp, zp_p, sf, zp_f) = (1.0f64 / 256.0, -128, 0.05f64, 3);
        // Host layouts: depth [N][D][H][W], features [N][C][H][W].
        let mut depth_f = vec![0f32; depth_q.len()];
        let mut feat_f = vec![0f32; feat_q.len()];
        for cam in 0..n {
            for pix in 0..hw {
                for b in 0..d {
                    depth_f[(cam * d + b) * hw + pix] =
                        (sp * (depth_q[(cam * hw + pix) * d + b] as i32 - zp_p) as f64) as f32;
                }
                for c in 0..ch {
                    feat_f[(cam * ch + c) * hw + pix] =
                        (sf * (feat_q[(cam * hw + pix) * ch + c] as i32 - zp_f) as f64) as f32;
                }
            }
        }
        let float = bev_pool(&t, &depth_f, &feat_f, ch).unwrap(); // [C][ny][nx]
        let max = float.iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
        assert!(max > 0.0);
        let (so, zp_o) = (max / 120.0, -4);
        let p = BevPoolParams::from_scales((sp, zp_p), (sf, zp_f), (so, zp_o)).unwrap();
        let mut out = vec![0i8; cells * ch]; // [ny][nx][C]
        core_pool::bev_pool(&valid, &depth_q, &feat_q, ch, &p, &mut out).unwrap();
        let mut fast = vec![0i8; out.len()];
        portable::bev_pool::bev_pool(&valid, &depth_q, &feat_q, ch, &p, &mut fast).unwrap();
        assert_eq!(fast, out);
        let mut off = 0;
        for cell in 0..cells {
            for c in 0..ch {
                let f = float[c * cells + cell] as f64;
                let want = ((f / so).round() + zp_o as f64).clamp(-128.0, 127.0) as i32;
                let got = out[cell * ch + c] as i32;
                assert!(
                    (got - want).abs() <= 1,
                    "cell {cell} c {c}: {got} vs {want}"
                );
                off += usize::from(got != want);
            }
        }
        eprintln!("tiny rig: {off} of {} outputs off by one LSB", out.len());
        // Uncovered cells hold the zero point, covered ones mostly do not.
        let covered: Vec<bool> = {
            let mut v = vec![false; cells];
            t.intervals.iter().for_each(|i| v[i.cell as usize] = true);
            v
        };
        for (cell, &cov) in covered.iter().enumerate() {
            if !cov {
                assert!(out[cell * ch..(cell + 1) * ch].iter().all(|&v| v == -4));
            }
        }
        assert!(covered.iter().any(|&c| c) && covered.iter().any(|&c| !c));
    }
}
