//! INT8 BEV pooling over precomputed tables (BEVPoolV2), reference version.
//!
//! # Layouts
//!
//! * Depth probabilities, int8 NHWC as the depth softmax writes them: `[N][H][W][D]`, depth
//!   bins innermost (softmax output: scale `1/256`, zero point `-128`).
//! * Context features, int8 NHWC `[N][H][W][C]`, zero point `zp_f`.
//! * Output, int8 NHWC `[1][ny][nx][C]`, cell `y * nx + x`.
//! * Tables, one entry per kept frustum point, sorted by cell:
//!   `ranks_depth[k] = ((n * H + h) * W + w) * D + d` (an index into the `[N][H][W][D]` depth
//!   tensor; the host builder's `[N][D][H][W]` index is converted by
//!   `quadbev_host::bev::PoolTables::to_core_layout`), `ranks_feat[k] = (n * H + h) * W + w`
//!   (the feature pixel, so `ranks_depth[k] / D == ranks_feat[k]`), and per interval (a run of
//!   points pooled into one cell) its first point, its length and its cell.
//!
//! # Widths
//!
//! One fixed set, the compact widths the host reports at paper size (`PoolTables::widths`):
//! `ranks_depth` u32 (paper: up to 498,432 entries), `ranks_feat` u16 (`N * H * W <= 65,536`),
//! interval start u32, length u16 and cell u16 (`nx * ny <= 65,536`). Per point `ranks_bev` is
//! not stored: the interval cells carry it, and the kernel needs nothing else. That is 6 bytes
//! per point and 8 per interval. Tables that do not fit these widths (a larger grid or feature
//! map) cannot be expressed, which the host converter reports as an error.
//!
//! # Arithmetic and the precision of each step
//!
//! For every interval and channel `c`:
//! `acc = sum over the run of (p_q - zp_p) * (f_q - zp_f)` in `i32`, then one requantization
//! `out = clamp(zp_out + M * acc, -128, 127)` with `M = s_p * s_f / s_out` as a
//! [`QuantizedMultiplier`].
//!
//! 1. `p_q - zp_p` and `f_q - zp_f` are exact integers in `[-255, 255]` (for the softmax
//!    depth, `[0, 255]` in units of `1/256`).
//! 2. Their product is exact in `i32`: `|product| <= 255 * 255 = 65,025`.
//! 3. The sum over a run of `L` points is exact in `i32` when `65,025 * L < 2^31`, i.e.
//!    `L <= 33,025` ([`MAX_RUN`]); validation rejects longer intervals. So `acc` is exactly
//!    `sum(p * f) / (s_p * s_f)` of the dequantized inputs: no rounding before the output.
//! 4. The only rounding is the requantization: `M` is a Q31 significand (relative error
//!    `<= 2^-31`) applied with the model's [`Rounding`], then the output zero point is added
//!    and the value saturated to int8. Single rounding gives the nearest output; gemmlowp's
//!    double rounding rounds the high multiply to an integer and then the divide by
//!    `2^right_shift` again, so a value within `2^-(right_shift + 1)` of a tie can land one
//!    LSB off. Measured by the suite's `bev_pool_within_one_lsb_of_float` against f64 pooling
//!    of the dequantized inputs: never more than 1 LSB; double rounding 447 of 410,771 outputs
//!    (0.11 %) off by one, single rounding 0 of 134,964.
//!
//! Cells that no interval covers are the output zero point (the quantized 0).

use crate::error::{check_len, checked_product, Error, Result};
use crate::fixed_point::{requantize, QuantizedMultiplier, Rounding};

/// Longest interval the `i32` accumulator holds exactly: `255 * 255 * 33,025 < 2^31 <=
/// 255 * 255 * 33,026`.
pub const MAX_RUN: usize = 33_025;

/// The geometry the tables index into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoolShape {
    /// Cameras N.
    pub cameras: usize,
    /// Depth bins D.
    pub depth_bins: usize,
    /// Feature map height H.
    pub feat_h: usize,
    /// Feature map width W.
    pub feat_w: usize,
    /// BEV grid width (x cells).
    pub nx: usize,
    /// BEV grid height (y cells).
    pub ny: usize,
}

impl PoolShape {
    /// Feature pixels `N * H * W`, checked.
    pub fn pixels(&self) -> Result<usize> {
        checked_product(&[self.cameras, self.feat_h, self.feat_w], "BEV pool pixels")
    }

    /// Elements of the depth tensor `N * H * W * D`, checked.
    pub fn depth_len(&self) -> Result<usize> {
        checked_product(
            &[self.cameras, self.feat_h, self.feat_w, self.depth_bins],
            "BEV pool depth tensor",
        )
    }

    /// BEV cells `nx * ny`, checked.
    pub fn cells(&self) -> Result<usize> {
        checked_product(&[self.nx, self.ny], "BEV grid")
    }

    /// Elements of the feature tensor `N * H * W * C`, checked.
    pub fn feat_len(&self, channels: usize) -> Result<usize> {
        checked_product(&[self.pixels()?, channels], "BEV pool feature tensor")
    }

    /// Elements of the output `ny * nx * C`, checked.
    pub fn output_len(&self, channels: usize) -> Result<usize> {
        checked_product(&[self.cells()?, channels], "BEV pool output")
    }

    fn check_nonzero(&self) -> Result<()> {
        let dims = [
            (self.cameras, "BEV pool cameras"),
            (self.depth_bins, "BEV pool depth bins"),
            (self.feat_h, "BEV pool feature height"),
            (self.feat_w, "BEV pool feature width"),
            (self.nx, "BEV grid nx"),
            (self.ny, "BEV grid ny"),
        ];
        match dims.iter().find(|(d, _)| *d == 0) {
            Some((_, what)) => Err(Error::ZeroDimension(what)),
            None => Ok(()),
        }
    }
}

/// The pooling tables as borrowed slices (the widths of the module doc), e.g. straight out of a
/// model blob. Not trusted: [`PoolTablesRef::validate`] turns it into [`ValidPoolTables`], the
/// only form the kernels accept.
#[derive(Debug, Clone, Copy)]
pub struct PoolTablesRef<'a> {
    /// Per point: index into the `[N][H][W][D]` depth tensor.
    pub ranks_depth: &'a [u32],
    /// Per point: feature pixel `(n * H + h) * W + w`.
    pub ranks_feat: &'a [u16],
    /// Per interval: its first point.
    pub interval_starts: &'a [u32],
    /// Per interval: its number of points, `1 ..= MAX_RUN`.
    pub interval_lens: &'a [u16],
    /// Per interval: its BEV cell `y * nx + x`, strictly increasing.
    pub interval_cells: &'a [u16],
}

/// Tables that passed [`PoolTablesRef::validate`] for a [`PoolShape`]: every index is in range,
/// so the kernels index within bounds and their accumulators cannot overflow.
#[derive(Debug, Clone, Copy)]
pub struct ValidPoolTables<'a> {
    tables: PoolTablesRef<'a>,
    shape: PoolShape,
    longest_run: usize,
}

const ERR_RANKS: &str = "BEV pool ranks_feat";
const ERR_STARTS: &str = "BEV pool interval starts";

impl<'a> PoolTablesRef<'a> {
    /// Checks the tables against `shape` (this runs at blob load):
    ///
    /// * no dimension is zero, and `N * H * W * D` and `nx * ny` do not overflow `usize`;
    /// * the per-point arrays have equal lengths, and so have the per-interval arrays;
    /// * `ranks_depth[k] < N * H * W * D`, `ranks_feat[k] < N * H * W`, and the depth index
    ///   lies in the feature pixel (`ranks_depth[k] / D == ranks_feat[k]`);
    /// * the intervals cover the points `0 .. kept` in order without gap or overlap
    ///   (`start[0] == 0`, `start[j + 1] == start[j] + len[j]`, the last ends at `kept`);
    /// * every length is in `1 ..= MAX_RUN`;
    /// * cells are strictly increasing and `< nx * ny`.
    ///
    /// Errors name the failed rule; nothing here panics or overflows.
    pub fn validate(self, shape: PoolShape) -> Result<ValidPoolTables<'a>> {
        shape.check_nonzero()?;
        let pixels = shape.pixels()?;
        let depth_len = shape.depth_len()?;
        let cells = shape.cells()?;
        let kept = self.ranks_depth.len();
        check_len(ERR_RANKS, kept, self.ranks_feat.len())?;
        let n_int = self.interval_starts.len();
        check_len("BEV pool interval lengths", n_int, self.interval_lens.len())?;
        check_len("BEV pool interval cells", n_int, self.interval_cells.len())?;
        for (&rd, &rf) in self.ranks_depth.iter().zip(self.ranks_feat) {
            // u32 -> usize cannot truncate on 32- and 64-bit targets; on a 16-bit one a value
            // that does not fit is out of range anyway.
            let rd = usize::try_from(rd)
                .map_err(|_| Error::InvalidParameter("BEV pool ranks_depth out of range"))?;
            if rd >= depth_len {
                return Err(Error::InvalidParameter("BEV pool ranks_depth out of range"));
            }
            let rf = rf as usize;
            if rf >= pixels {
                return Err(Error::InvalidParameter("BEV pool ranks_feat out of range"));
            }
            if rd / shape.depth_bins != rf {
                return Err(Error::InvalidParameter(
                    "BEV pool ranks_depth is not in the pixel of ranks_feat",
                ));
            }
        }
        let mut next = 0usize;
        let mut prev_cell: Option<u16> = None;
        let mut longest_run = 0usize;
        let intervals = self
            .interval_starts
            .iter()
            .zip(self.interval_lens)
            .zip(self.interval_cells);
        for ((&start, &len), &cell) in intervals {
            if usize::try_from(start).ok() != Some(next) {
                return Err(Error::InvalidParameter(
                    "BEV pool intervals leave a gap or overlap",
                ));
            }
            let len = len as usize;
            if len == 0 {
                return Err(Error::InvalidParameter("BEV pool empty interval"));
            }
            if len > MAX_RUN {
                return Err(Error::InvalidParameter(
                    "BEV pool interval longer than MAX_RUN",
                ));
            }
            next = next
                .checked_add(len)
                .ok_or(Error::SizeOverflow(ERR_STARTS))?;
            if next > kept {
                return Err(Error::InvalidParameter(
                    "BEV pool interval runs past the points",
                ));
            }
            if cell as usize >= cells {
                return Err(Error::InvalidParameter("BEV pool cell out of range"));
            }
            if prev_cell.is_some_and(|p| p >= cell) {
                return Err(Error::InvalidParameter(
                    "BEV pool cells not strictly increasing",
                ));
            }
            prev_cell = Some(cell);
            longest_run = longest_run.max(len);
        }
        if next != kept {
            return Err(Error::InvalidParameter(
                "BEV pool intervals do not cover every point",
            ));
        }
        Ok(ValidPoolTables {
            tables: self,
            shape,
            longest_run,
        })
    }

    /// Tables that passed [`PoolTablesRef::validate`] for `shape` before (at blob load), taken
    /// again without the pass over the points: only the longest run is recomputed (one pass
    /// over the intervals). Only for tables a load has validated: the kernels rely on every
    /// rule of `validate`.
    pub(crate) fn trusted(self, shape: PoolShape) -> ValidPoolTables<'a> {
        let longest_run = self
            .interval_lens
            .iter()
            .map(|&l| l as usize)
            .max()
            .unwrap_or(0);
        ValidPoolTables {
            tables: self,
            shape,
            longest_run,
        }
    }
}

impl<'a> ValidPoolTables<'a> {
    /// The validated slices.
    pub fn tables(&self) -> PoolTablesRef<'a> {
        self.tables
    }

    /// The shape they were validated for.
    pub fn shape(&self) -> PoolShape {
        self.shape
    }

    /// Kept frustum points.
    pub fn kept_points(&self) -> usize {
        self.tables.ranks_depth.len()
    }

    /// Number of intervals (= covered cells).
    pub fn intervals(&self) -> usize {
        self.tables.interval_starts.len()
    }

    /// Length of the longest interval (`<= MAX_RUN`).
    pub fn longest_run(&self) -> usize {
        self.longest_run
    }

    /// Multiply-accumulates of one call with `channels` channels (kept points times channels).
    pub fn macs(&self, channels: usize) -> Option<usize> {
        self.kept_points().checked_mul(channels)
    }
}

/// Quantization of a BEV pooling: the two input zero points, the output multiplier and zero
/// point, and the rounding mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BevPoolParams {
    /// Zero point of the depth probabilities (the softmax output: -128).
    pub depth_zero_point: i32,
    /// Zero point of the context features.
    pub feat_zero_point: i32,
    /// `s_p * s_f / s_out`.
    pub multiplier: QuantizedMultiplier,
    /// Output zero point.
    pub output_zero_point: i32,
    /// Rounding mode of the model.
    pub rounding: Rounding,
}

impl BevPoolParams {
    /// Parameters from `(scale, zero point)` of the depth, the features and the output
    /// (host side), with the default rounding.
    pub fn from_scales(depth: (f64, i32), feat: (f64, i32), output: (f64, i32)) -> Result<Self> {
        if !(depth.0 > 0.0 && feat.0 > 0.0 && output.0 > 0.0) {
            return Err(Error::InvalidParameter("BEV pool scales must be > 0"));
        }
        let p = Self {
            depth_zero_point: depth.1,
            feat_zero_point: feat.1,
            multiplier: QuantizedMultiplier::from_real(depth.0 * feat.0 / output.0)?,
            output_zero_point: output.1,
            rounding: Rounding::default(),
        };
        p.check()?;
        Ok(p)
    }

    /// Checks the zero points (each in `[-128, 127]`) and the multiplier's contract.
    pub fn check(&self) -> Result<()> {
        let zps = [
            self.depth_zero_point,
            self.feat_zero_point,
            self.output_zero_point,
        ];
        if zps.iter().any(|z| !(-128..=127).contains(z)) {
            return Err(Error::InvalidParameter(
                "BEV pool zero point outside [-128, 127]",
            ));
        }
        QuantizedMultiplier::from_parts(self.multiplier.multiplier, self.multiplier.shift)?;
        Ok(())
    }

    /// The output zero point as int8 (valid after [`BevPoolParams::check`]).
    pub(crate) fn output_zero_point_i8(&self) -> i8 {
        self.output_zero_point.clamp(-128, 127) as i8
    }
}

/// The checks every BEV pooling kernel runs before touching the output: the parameters, a
/// non-zero channel count and the three buffer lengths against the validated shape.
pub(crate) fn check_call(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    params: &BevPoolParams,
    output: &[i8],
) -> Result<()> {
    params.check()?;
    if channels == 0 {
        return Err(Error::ZeroDimension("BEV pool channels"));
    }
    let shape = tables.shape();
    check_len("BEV pool depth", shape.depth_len()?, depth.len())?;
    check_len("BEV pool features", shape.feat_len(channels)?, feat.len())?;
    check_len("BEV pool output", shape.output_len(channels)?, output.len())?;
    Ok(())
}

/// BEV pooling, reference version (module doc: layouts and arithmetic). `depth` is
/// `[N][H][W][D]`, `feat` `[N][H][W][C]`, `output` `[ny][nx][C]` with `C = channels`. On error
/// the output is untouched.
pub fn bev_pool(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    params: &BevPoolParams,
    output: &mut [i8],
) -> Result<()> {
    check_call(tables, depth, feat, channels, params, output)?;
    output.fill(params.output_zero_point_i8());
    let t = tables.tables();
    let (zp_p, zp_f) = (params.depth_zero_point, params.feat_zero_point);
    let intervals = t
        .interval_starts
        .iter()
        .zip(t.interval_lens)
        .zip(t.interval_cells);
    for ((&start, &len), &cell) in intervals {
        // Validated: start + len <= kept, cell < nx * ny, every rank below its range.
        let (s, e) = (start as usize, start as usize + len as usize);
        for c in 0..channels {
            let mut acc = 0i32;
            for k in s..e {
                let p = depth[t.ranks_depth[k] as usize] as i32 - zp_p;
                let f = feat[t.ranks_feat[k] as usize * channels + c] as i32 - zp_f;
                // Exact: |p * f| <= 65,025 and len <= MAX_RUN.
                acc += p * f;
            }
            output[cell as usize * channels + c] = requantize(
                acc,
                params.multiplier,
                params.rounding,
                params.output_zero_point,
                i8::MIN,
                i8::MAX,
            );
        }
    }
    Ok(())
}

/// The checks every accumulating BEV pooling kernel runs before touching the accumulator:
/// a non-zero channel count and the three buffer lengths against the validated shape.
pub(crate) fn check_accumulate(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    acc: &[i32],
) -> Result<()> {
    if channels == 0 {
        return Err(Error::ZeroDimension("BEV pool channels"));
    }
    let shape = tables.shape();
    check_len("BEV pool depth", shape.depth_len()?, depth.len())?;
    check_len("BEV pool features", shape.feat_len(channels)?, feat.len())?;
    check_len(
        "BEV pool accumulator",
        shape.output_len(channels)?,
        acc.len(),
    )?;
    Ok(())
}

/// BEV pooling into an `i32` accumulator, reference version: for every interval and channel
/// `acc[cell][c] += sum over the run of (p_q - zp_p) * (f_q - zp_f)`, no requantization. The
/// camera-streamed schedule pools each camera's points with its own tables (`cameras = 1`)
/// into one accumulator and requantizes once ([`requantize_accumulator`]): integer addition
/// does not care about order, so the result is [`bev_pool`]'s over the batched tables, bit for
/// bit, as long as no cell holds more than [`MAX_RUN`] points over all cameras (which the
/// batched tables' validation guarantees for tables split from them). The additions wrap
/// (defined, never a panic) on tables crafted past that bound. On error `acc` is untouched.
pub fn bev_pool_accumulate(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    zero_points: (i32, i32),
    acc: &mut [i32],
) -> Result<()> {
    check_accumulate(tables, depth, feat, channels, acc)?;
    let t = tables.tables();
    let (zp_p, zp_f) = zero_points;
    let intervals = t
        .interval_starts
        .iter()
        .zip(t.interval_lens)
        .zip(t.interval_cells);
    for ((&start, &len), &cell) in intervals {
        // Validated: start + len <= kept, cell < nx * ny, every rank below its range.
        let (s, e) = (start as usize, start as usize + len as usize);
        for c in 0..channels {
            let mut sum = 0i32;
            for k in s..e {
                let p = depth[t.ranks_depth[k] as usize] as i32 - zp_p;
                let f = feat[t.ranks_feat[k] as usize * channels + c] as i32 - zp_f;
                // Exact: |p * f| <= 65,025 and len <= MAX_RUN.
                sum += p * f;
            }
            let a = &mut acc[cell as usize * channels + c];
            *a = a.wrapping_add(sum);
        }
    }
    Ok(())
}

/// The accumulator of [`bev_pool_accumulate`] requantized into the int8 BEV:
/// `out = clamp(zp_out + M * acc, -128, 127)`, the same single requantization per cell and
/// channel as [`bev_pool`] (a cell no point reached holds 0 and becomes the zero point).
pub fn requantize_accumulator(
    acc: &[i32],
    multiplier: QuantizedMultiplier,
    rounding: Rounding,
    output_zero_point: i32,
    output: &mut [i8],
) -> Result<()> {
    check_len("requantize output", acc.len(), output.len())?;
    if !(-128..=127).contains(&output_zero_point) {
        return Err(Error::InvalidParameter(
            "requantize zero point outside [-128, 127]",
        ));
    }
    QuantizedMultiplier::from_parts(multiplier.multiplier, multiplier.shift)?;
    for (o, &a) in output.iter_mut().zip(acc) {
        *o = requantize(a, multiplier, rounding, output_zero_point, i8::MIN, i8::MAX);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHAPE: PoolShape = PoolShape {
        cameras: 1,
        depth_bins: 2,
        feat_h: 1,
        feat_w: 2,
        nx: 2,
        ny: 2,
    };

    /// Points (pixel, bin -> cell): (0, 0) -> 3, (1, 1) -> 3, (1, 0) -> 0. Sorted by cell:
    /// cell 0: [(rd 2, rf 1)]; cell 3: [(rd 0, rf 0), (rd 3, rf 1)].
    const RD: [u32; 3] = [2, 0, 3];
    const RF: [u16; 3] = [1, 0, 1];
    const STARTS: [u32; 2] = [0, 1];
    const LENS: [u16; 2] = [1, 2];
    const CELLS: [u16; 2] = [0, 3];

    fn hand_tables() -> PoolTablesRef<'static> {
        PoolTablesRef {
            ranks_depth: &RD,
            ranks_feat: &RF,
            interval_starts: &STARTS,
            interval_lens: &LENS,
            interval_cells: &CELLS,
        }
    }

    #[test]
    fn hand_worked_case() {
        let t = hand_tables().validate(SHAPE).unwrap();
        assert_eq!((t.kept_points(), t.intervals(), t.longest_run()), (3, 2, 2));
        // Depth [pixel][bin], scale 1/256, zp -128: pixel 0 = (0.25, 0.75), pixel 1 =
        // (0.5, 0.75).
        let depth = [-64i8, 64, 0, 64];
        // Features [pixel][c], scale 0.5, zp 10: pixel 0 = (2, -2), pixel 1 = (5, 0).
        let feat = [14i8, 6, 20, 10];
        // Output scale 0.125, zp -3: M = (1/256 * 0.5) / 0.125 = 1/64.
        let p = BevPoolParams::from_scales((1.0 / 256.0, -128), (0.5, 10), (0.125, -3)).unwrap();
        let mut out = [99i8; 8];
        bev_pool(&t, &depth, &feat, 2, &p, &mut out).unwrap();
        // cell 0: 0.5 * (5, 0) = (2.5, 0) -> (20, 0) LSB; acc (128 * 10, 0) = (1280, 0).
        // cell 3: 0.25 * (2, -2) + 0.75 * (5, 0) = (4.25, -0.5) -> (34, -4) LSB;
        //         acc (64 * 4 + 192 * 10, 64 * -4) = (2176, -256).
        // cells 1, 2: the zero point.
        assert_eq!(out, [17, -3, -3, -3, -3, -3, 31, -7]);
    }

    #[test]
    fn hand_worked_ties_follow_the_rounding_mode() {
        let t = hand_tables().validate(SHAPE).unwrap();
        // One point of cell 3 with p - zp = 1 and f - zp = -32 (the other 0): acc = -32, and
        // M = 1/64 makes it -0.5: double rounding goes away from zero (-1), single toward +inf.
        let depth = [-127i8, -128, -128, -128];
        let feat = [-32i8, 32, 0, 0];
        let mut p =
            BevPoolParams::from_scales((1.0 / 256.0, -128), (0.25, 0), (1.0 / 16.0, 0)).unwrap();
        let mut out = [0i8; 8];
        bev_pool(&t, &depth, &feat, 2, &p, &mut out).unwrap();
        assert_eq!(out, [0, 0, 0, 0, 0, 0, -1, 1]);
        p.rounding = Rounding::Single;
        bev_pool(&t, &depth, &feat, 2, &p, &mut out).unwrap();
        assert_eq!(out, [0, 0, 0, 0, 0, 0, 0, 1]);
    }

    #[test]
    fn saturates_and_handles_the_longest_run() {
        // MAX_RUN points of one pixel and bin in one cell, every term 255 * -255: the most
        // negative accumulator, exactly representable, saturating the output to -128.
        let rd = vec![0u32; MAX_RUN];
        let rf = vec![0u16; MAX_RUN];
        let t = PoolTablesRef {
            ranks_depth: &rd,
            ranks_feat: &rf,
            interval_starts: &[0],
            interval_lens: &[MAX_RUN as u16],
            interval_cells: &[1],
        };
        let shape = PoolShape {
            cameras: 1,
            depth_bins: 1,
            feat_h: 1,
            feat_w: 1,
            nx: 2,
            ny: 1,
        };
        let t = t.validate(shape).unwrap();
        let p = BevPoolParams {
            depth_zero_point: -128,
            feat_zero_point: 127,
            multiplier: QuantizedMultiplier::from_real(1e-9).unwrap(),
            output_zero_point: 5,
            rounding: Rounding::Double,
        };
        let mut out = [0i8; 2];
        bev_pool(&t, &[127], &[-128], 1, &p, &mut out).unwrap();
        // acc = -65,025 * 33,025 = -2,147,450,625; * 1e-9 = -2.147 -> -2, + 5.
        assert_eq!(out, [5, 3]);
        let p = BevPoolParams {
            multiplier: QuantizedMultiplier::from_real(1e-3).unwrap(),
            ..p
        };
        bev_pool(&t, &[127], &[-128], 1, &p, &mut out).unwrap();
        assert_eq!(out, [5, -128]);
    }

    fn expect_invalid(t: PoolTablesRef<'_>, shape: PoolShape, why: &str) {
        match t.validate(shape) {
            Err(Error::InvalidParameter(_))
            | Err(Error::BufferLength { .. })
            | Err(Error::ZeroDimension(_))
            | Err(Error::SizeOverflow(_)) => {}
            other => panic!("{why}: expected an error, got {other:?}"),
        }
    }

    #[test]
    fn validation_rejects_each_kind_of_bad_table() {
        let good = hand_tables();
        assert!(good.validate(SHAPE).is_ok());
        // Index out of range.
        expect_invalid(
            PoolTablesRef {
                ranks_depth: &[2, 0, 4],
                ..good
            },
            SHAPE,
            "ranks_depth = N*H*W*D",
        );
        expect_invalid(
            PoolTablesRef {
                ranks_feat: &[1, 0, 2],
                ..good
            },
            SHAPE,
            "ranks_feat = N*H*W",
        );
        // Depth index of another pixel.
        expect_invalid(
            PoolTablesRef {
                ranks_depth: &[2, 2, 3],
                ..good
            },
            SHAPE,
            "ranks_depth not in pixel",
        );
        // Cell out of range, unsorted, repeated.
        for cells in [[0u16, 4], [3, 0], [3, 3]] {
            expect_invalid(
                PoolTablesRef {
                    interval_cells: &cells,
                    ..good
                },
                SHAPE,
                "cells",
            );
        }
        // Gapped, overlapping, empty, short, past the end.
        let bad_intervals: [(&[u32], &[u16]); 6] = [
            (&[0, 2], &[1, 1]),
            (&[0, 0], &[1, 2]),
            (&[1, 1], &[1, 2]),
            (&[0, 1], &[1, 1]),
            (&[0, 1], &[1, 3]),
            (&[0, 1], &[0, 2]),
        ];
        for (starts, lens) in bad_intervals {
            expect_invalid(
                PoolTablesRef {
                    interval_starts: starts,
                    interval_lens: lens,
                    ..good
                },
                SHAPE,
                "intervals",
            );
        }
        // Array lengths disagree.
        expect_invalid(
            PoolTablesRef {
                ranks_feat: &[1, 0],
                ..good
            },
            SHAPE,
            "ranks_feat length",
        );
        expect_invalid(
            PoolTablesRef {
                interval_cells: &[0],
                ..good
            },
            SHAPE,
            "cells length",
        );
        // Zero and overflowing shapes.
        expect_invalid(good, PoolShape { nx: 0, ..SHAPE }, "nx = 0");
        expect_invalid(
            good,
            PoolShape {
                cameras: usize::MAX,
                ..SHAPE
            },
            "overflow",
        );
        // A run one longer than MAX_RUN.
        let rd = vec![0u32; MAX_RUN + 1];
        let rf = vec![0u16; MAX_RUN + 1];
        let one = PoolShape {
            cameras: 1,
            depth_bins: 1,
            feat_h: 1,
            feat_w: 1,
            nx: 1,
            ny: 1,
        };
        let long = PoolTablesRef {
            ranks_depth: &rd,
            ranks_feat: &rf,
            interval_starts: &[0],
            interval_lens: &[(MAX_RUN + 1) as u16],
            interval_cells: &[0],
        };
        expect_invalid(long, one, "run too long");
        // The same points split into two cells are fine.
        let split = PoolTablesRef {
            interval_starts: &[0, 1],
            interval_lens: &[1, MAX_RUN as u16],
            interval_cells: &[0, 1],
            ..long
        };
        assert!(split.validate(PoolShape { nx: 2, ..one }).is_ok());
    }

    #[test]
    fn empty_tables_give_the_zero_point_and_bad_calls_are_errors() {
        let t = PoolTablesRef {
            ranks_depth: &[],
            ranks_feat: &[],
            interval_starts: &[],
            interval_lens: &[],
            interval_cells: &[],
        }
        .validate(SHAPE)
        .unwrap();
        let p = BevPoolParams::from_scales((1.0 / 256.0, -128), (0.5, 0), (0.1, 7)).unwrap();
        let mut out = [0i8; 12];
        bev_pool(&t, &[0; 4], &[0; 6], 3, &p, &mut out).unwrap();
        assert_eq!(out, [7; 12]);
        let mut out = [1i8; 12];
        assert!(bev_pool(&t, &[0; 3], &[0; 6], 3, &p, &mut out).is_err());
        assert!(bev_pool(&t, &[0; 4], &[0; 5], 3, &p, &mut out).is_err());
        assert!(bev_pool(&t, &[0; 4], &[0; 6], 3, &p, &mut out[1..]).is_err());
        assert!(bev_pool(&t, &[0; 4], &[], 0, &p, &mut []).is_err());
        let bad = BevPoolParams {
            feat_zero_point: 128,
            ..p
        };
        assert!(bev_pool(&t, &[0; 4], &[0; 6], 3, &bad, &mut out).is_err());
        assert_eq!(out, [1; 12], "output untouched on error");
        assert!(BevPoolParams::from_scales((0.0, 0), (1.0, 0), (1.0, 0)).is_err());
    }
}
