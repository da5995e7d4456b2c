//! General bilinear resampling of an int8 NHWC tensor over a sampling grid (reference).
//!
//! One kernel serves the BEV grid transforms of the map and occupancy heads and the ego-motion
//! warp of temporal fusion (bilinear, `align_corners = true`, zero padding).
//!
//! # Interface
//!
//! * `grid`: one `[x, y]` pair per output pixel (`n * out_h * out_w` pairs, batch-major), in
//!   **normalized** coordinates as PyTorch's `grid_sample`: `-1` and `+1` are the left/top and
//!   right/bottom edges of the input. The Q-format is part of the interface: [`GridCoord`] is
//!   `fixed::types::I16F16` (16 fraction bits, range `[-32768, 32768)`).
//! * Unnormalization (PyTorch's rule): `align_corners = true`: `p = (g + 1) / 2 * (size - 1)`;
//!   `false`: `p = ((g + 1) * size - 1) / 2`. It is computed exactly in Q17 with 64-bit
//!   integers (`(g_raw + 2^16) * (size - 1)`, resp. `(g_raw + 2^16) * size - 2^16`).
//! * Padding: zeros in the real domain, i.e. a corner outside the input contributes the input
//!   zero point (PyTorch's `padding_mode = "zeros"`).
//! * Output requantization from `(s_in, zp_in)` to `(s_out, zp_out)`.
//!
//! # Precision and rounding
//!
//! `i0 = floor(p)`; the fraction (Q17, exact) is rounded to an axis weight in Q11 (ties up), the
//! other axis weight is `2^11 - w1`, and the four corner weights are products in Q22 that sum to
//! exactly `2^22`. The accumulator `acc = sum w * (x - zp_in)` over the in-bounds corners is
//! exact in `i32` (`|acc| <= 255 * 2^22 < 2^30`). The output is
//! `clamp(zp_out + M * acc)` with `M = s_in / s_out * 2^-22` as one [`QuantizedMultiplier`]
//! (the model's [`Rounding`]; default double rounding, to nearest). Error against a float
//! bilinear on the dequantized input at the same (I16F16) coordinates, quantized to the output
//! grid: at most `0.5 + (s_in / s_out) * 2 * 2^-12 * 255 + 2^-21` LSB, below 1 LSB for
//! `s_in / s_out <= 3`. Integer-pixel grids are exact.

use super::Nhwc;
use crate::error::{check_len, Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};
use fixed::types::I16F16;

/// A normalized grid coordinate: Q16.16.
pub type GridCoord = I16F16;

/// Fraction bits of the unnormalized pixel coordinate.
const P_BITS: u32 = 17;
/// Fraction bits of one axis weight.
pub const AXIS_WEIGHT_BITS: u32 = 11;
const ONE_AXIS: i32 = 1 << AXIS_WEIGHT_BITS;

/// Quantization and coordinate convention of a resample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ResampleParams {
    /// Input zero point, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Output zero point, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `s_in / s_out * 2^-22` (the Q22 weights folded in).
    pub multiplier: QuantizedMultiplier,
    /// Rounding of the requantization.
    pub rounding: Rounding,
    /// PyTorch's `align_corners`.
    pub align_corners: bool,
}

impl ResampleParams {
    /// Builds the parameters from the input and output quantization. Errors for non-positive
    /// scales, zero points outside int8, or `s_in / s_out` outside `[2^-10, 2^52)`.
    pub fn from_scales(input: (f64, i32), output: (f64, i32), align_corners: bool) -> Result<Self> {
        for s in [input.0, output.0] {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::InvalidParameter(
                    "resample scale must be finite and > 0",
                ));
            }
        }
        let real = input.0 / output.0 / (1u64 << (2 * AXIS_WEIGHT_BITS)) as f64;
        let multiplier = QuantizedMultiplier::from_real(real)?;
        if multiplier.multiplier == 0 || multiplier.shift < -31 {
            return Err(Error::MultiplierOutOfRange);
        }
        let p = Self {
            input_zero_point: input.1,
            output_zero_point: output.1,
            multiplier,
            rounding: Rounding::Double,
            align_corners,
        };
        p.check()?;
        Ok(p)
    }

    /// Checks the stored fields.
    pub fn check(&self) -> Result<()> {
        for zp in [self.input_zero_point, self.output_zero_point] {
            if !(-128..=127).contains(&zp) {
                return Err(Error::InvalidParameter(
                    "resample zero point outside [-128, 127]",
                ));
            }
        }
        QuantizedMultiplier::from_parts(self.multiplier.multiplier, self.multiplier.shift)?;
        Ok(())
    }

    /// Requantizes an accumulator.
    #[inline]
    pub(crate) fn finish(&self, acc: i32) -> i8 {
        let y = self
            .multiplier
            .apply(acc, self.rounding)
            .saturating_add(self.output_zero_point);
        y.clamp(-128, 127) as i8
    }
}

/// One axis of a sample: first index (may be outside the input) and the Q11 weight of the
/// second (`i0 + 1`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisSample {
    /// `floor(p)`.
    pub i0: i64,
    /// Weight of `i0 + 1` in Q11; `i0` weighs `2048 - w1`.
    pub w1: i32,
}

/// Unnormalizes `g` along an axis of `size` elements (`size <= i32::MAX`, checked by the
/// kernel) and splits it into index and weight.
#[inline]
pub(crate) fn axis_sample(g: GridCoord, size: usize, align_corners: bool) -> AxisSample {
    let g = g.to_bits() as i64 + (1 << 16);
    let size = size as i64;
    // |p| < 2^33 * 2^31: no overflow in i64.
    let p = if align_corners {
        g * (size - 1)
    } else {
        g * size - (1 << 16)
    };
    let i0 = p >> P_BITS; // floor
    let frac = p & ((1 << P_BITS) - 1);
    let w1 =
        ((frac + (1 << (P_BITS - AXIS_WEIGHT_BITS - 1))) >> (P_BITS - AXIS_WEIGHT_BITS)) as i32;
    AxisSample { i0, w1 }
}

/// The normalized coordinate of pixel position `p` (in input pixels, `0` = centre of the first
/// pixel) along an axis of `size`, rounded to the nearest I16F16: the host-side inverse of the
/// kernel's unnormalization, for building grids.
pub fn pixel_to_normalized(p: f64, size: usize, align_corners: bool) -> Result<GridCoord> {
    if size == 0 {
        return Err(Error::ZeroDimension("resample axis"));
    }
    let s = size as f64;
    let g = if align_corners {
        if size == 1 {
            0.0
        } else {
            2.0 * p / (s - 1.0) - 1.0
        }
    } else {
        (2.0 * p + 1.0) / s - 1.0
    };
    GridCoord::checked_from_num(g).ok_or(Error::InvalidParameter(
        "grid coordinate out of I16F16 range",
    ))
}

/// Validates shapes and buffers; returns the output shape.
pub(crate) fn check_resample(
    input: &[i8],
    shape: Nhwc,
    grid: &[[GridCoord; 2]],
    out_h: usize,
    out_w: usize,
    params: &ResampleParams,
    output: &[i8],
) -> Result<Nhwc> {
    shape.check_nonzero("resample input")?;
    let out = Nhwc::new(shape.n, out_h, out_w, shape.c);
    out.check_nonzero("resample output")?;
    params.check()?;
    if shape.h > i32::MAX as usize || shape.w > i32::MAX as usize {
        return Err(Error::SizeOverflow("resample input extent"));
    }
    check_len("resample input", shape.len()?, input.len())?;
    check_len(
        "resample grid",
        Nhwc::new(shape.n, out_h, out_w, 1).len()?,
        grid.len(),
    )?;
    check_len("resample output", out.len()?, output.len())?;
    Ok(out)
}

/// Bilinear resampling of `input` (`shape`) at the `grid` points into `output`
/// (`n x out_h x out_w x c`), reference version (one output element at a time).
pub fn resample_bilinear(
    input: &[i8],
    shape: Nhwc,
    grid: &[[GridCoord; 2]],
    out_h: usize,
    out_w: usize,
    params: &ResampleParams,
    output: &mut [i8],
) -> Result<()> {
    let out = check_resample(input, shape, grid, out_h, out_w, params, output)?;
    let (h, w, c) = (shape.h as i64, shape.w as i64, shape.c);
    let zp = params.input_zero_point;
    let mut o = 0;
    for n in 0..out.n {
        for pix in 0..out_h * out_w {
            let [gx, gy] = grid[n * out_h * out_w + pix];
            let sx = axis_sample(gx, shape.w, params.align_corners);
            let sy = axis_sample(gy, shape.h, params.align_corners);
            for ch in 0..c {
                let mut acc = 0i32;
                for (dy, wy) in [(0, ONE_AXIS - sy.w1), (1, sy.w1)] {
                    for (dx, wx) in [(0, ONE_AXIS - sx.w1), (1, sx.w1)] {
                        let (y, x) = (sy.i0 + dy, sx.i0 + dx);
                        if (0..h).contains(&y) && (0..w).contains(&x) {
                            let i = ((n * shape.h + y as usize) * shape.w + x as usize) * c + ch;
                            acc += wy * wx * (input[i] as i32 - zp);
                        }
                    }
                }
                output[o] = params.finish(acc);
                o += 1;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(v: f64) -> GridCoord {
        GridCoord::from_num(v)
    }

    #[test]
    fn unnormalize_hand_worked() {
        // align_corners: size 5, g = -1 -> 0, g = 0 -> 2, g = 1 -> 4, g = 0.25 -> 2.5.
        assert_eq!(axis_sample(g(-1.0), 5, true), AxisSample { i0: 0, w1: 0 });
        assert_eq!(axis_sample(g(0.0), 5, true), AxisSample { i0: 2, w1: 0 });
        assert_eq!(axis_sample(g(1.0), 5, true), AxisSample { i0: 4, w1: 0 });
        assert_eq!(
            axis_sample(g(0.25), 5, true),
            AxisSample { i0: 2, w1: 1024 }
        );
        // not aligned: size 4, p = ((g + 1) * 4 - 1) / 2: g = -1 -> -0.5, g = -0.75 -> 0,
        // g = 1 -> 3.5.
        assert_eq!(
            axis_sample(g(-1.0), 4, false),
            AxisSample { i0: -1, w1: 1024 }
        );
        assert_eq!(axis_sample(g(-0.75), 4, false), AxisSample { i0: 0, w1: 0 });
        assert_eq!(
            axis_sample(g(1.0), 4, false),
            AxisSample { i0: 3, w1: 1024 }
        );
        assert_eq!(pixel_to_normalized(2.5, 5, true).unwrap(), g(0.25));
        assert_eq!(pixel_to_normalized(0.0, 4, false).unwrap(), g(-0.75));
    }

    #[test]
    fn hand_worked_sample_with_zero_padding() {
        // 1x2x2x1 input [[10, 20], [30, 40]], zp 0, same scale. align_corners true.
        let x = [10i8, 20, 30, 40];
        let p = ResampleParams::from_scales((0.1, 0), (0.1, 0), true).unwrap();
        // Centre (0, 0) -> p = (0.5, 0.5): mean 25. Edge midpoint (1, 0) -> x = 1, y = 0.5:
        // 30. Outside half a pixel right (x = 2 -> p = 1.5 at y = 0 -> p = 0.5):
        // half of (20+40)/2 with the other half zero padding -> 15.
        let grid = [[g(0.0), g(0.0)], [g(1.0), g(0.0)], [g(2.0), g(0.0)]];
        let mut y = [0i8; 3];
        resample_bilinear(&x, Nhwc::new(1, 2, 2, 1), &grid, 1, 3, &p, &mut y).unwrap();
        assert_eq!(y, [25, 30, 15]);
        // Zero point 5: padding contributes the zero point; output zp -3, s_out = 2 s_in:
        // centre: (25 - 5) / 2 - 3 = 7; edge: (30 - 5) / 2 = 12.5 -> 13 - 3 = 10;
        // outside: ((30 - 5) / 2) / 2 = 6.25 -> 6 - 3 = 3.
        let p = ResampleParams::from_scales((0.1, 5), (0.2, -3), true).unwrap();
        resample_bilinear(&x, Nhwc::new(1, 2, 2, 1), &grid, 1, 3, &p, &mut y).unwrap();
        assert_eq!(y, [7, 10, 3]);
    }

    /// Deterministic xorshift for test data.
    fn rng(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    fn data(len: usize, seed: u64) -> Vec<i8> {
        let mut s = seed;
        (0..len).map(|_| rng(&mut s) as u8 as i8).collect()
    }

    /// A grid sampling pixel `(x + dx, y + dy)` for every output pixel; sizes chosen so that
    /// integer pixels are exact in I16F16 (`size - 1` a power of two when aligned, `size` a
    /// power of two otherwise).
    fn shifted_grid(s: Nhwc, dx: i64, dy: i64, ac: bool) -> Vec<[GridCoord; 2]> {
        let mut grid = Vec::new();
        for _ in 0..s.n {
            for y in 0..s.h as i64 {
                for x in 0..s.w as i64 {
                    grid.push([
                        pixel_to_normalized((x + dx) as f64, s.w, ac).unwrap(),
                        pixel_to_normalized((y + dy) as f64, s.h, ac).unwrap(),
                    ]);
                }
            }
        }
        grid
    }

    #[test]
    fn integer_pixel_grid_is_identity_and_shift_is_exact() {
        for (ac, s) in [
            (true, Nhwc::new(2, 9, 5, 3)),
            (false, Nhwc::new(2, 8, 4, 3)),
            (true, Nhwc::new(1, 17, 33, 2)),
        ] {
            let x = data(s.len().unwrap(), 7 + s.w as u64);
            let p = ResampleParams::from_scales((0.05, -7), (0.05, -7), ac).unwrap();
            let mut y = vec![0i8; x.len()];
            resample_bilinear(&x, s, &shifted_grid(s, 0, 0, ac), s.h, s.w, &p, &mut y).unwrap();
            assert_eq!(y, x, "identity, align_corners {ac}");
            // Same scale, other zero point: x - zp_in + zp_out, saturated.
            let q = ResampleParams::from_scales((0.05, -7), (0.05, 3), ac).unwrap();
            resample_bilinear(&x, s, &shifted_grid(s, 0, 0, ac), s.h, s.w, &q, &mut y).unwrap();
            let want: Vec<i8> = x.iter().map(|&v| (v as i32 + 10).min(127) as i8).collect();
            assert_eq!(y, want);
            for (dx, dy) in [(1i64, 0i64), (-2, 1), (3, -3)] {
                let grid = shifted_grid(s, dx, dy, ac);
                resample_bilinear(&x, s, &grid, s.h, s.w, &p, &mut y).unwrap();
                for n in 0..s.n {
                    for yy in 0..s.h as i64 {
                        for xx in 0..s.w as i64 {
                            let (sy, sx) = (yy + dy, xx + dx);
                            for c in 0..s.c {
                                let o = y[((n * s.h + yy as usize) * s.w + xx as usize) * s.c + c];
                                let inside =
                                    (0..s.h as i64).contains(&sy) && (0..s.w as i64).contains(&sx);
                                let want = if inside {
                                    x[((n * s.h + sy as usize) * s.w + sx as usize) * s.c + c]
                                } else {
                                    -7 // zero padding: the zero point
                                };
                                assert_eq!(o, want, "shift ({dx}, {dy}) at ({yy}, {xx})");
                            }
                        }
                    }
                }
            }
        }
    }

    /// PyTorch `grid_sample` (bilinear, zeros) in f64 on the dequantized input, quantized to
    /// the output grid (half away from zero).
    #[allow(clippy::too_many_arguments)]
    fn float_resample(
        x: &[i8],
        s: Nhwc,
        grid: &[[GridCoord; 2]],
        oh: usize,
        ow: usize,
        qi: (f64, i32),
        qo: (f64, i32),
        ac: bool,
    ) -> Vec<i8> {
        let un = |g: GridCoord, size: usize| {
            let g = g.to_num::<f64>();
            if ac {
                (g + 1.0) / 2.0 * (size - 1) as f64
            } else {
                ((g + 1.0) * size as f64 - 1.0) / 2.0
            }
        };
        let mut out = Vec::new();
        for n in 0..s.n {
            for pix in 0..oh * ow {
                let [gx, gy] = grid[n * oh * ow + pix];
                let (px, py) = (un(gx, s.w), un(gy, s.h));
                let (x0, y0) = (px.floor(), py.floor());
                let (lx, ly) = (px - x0, py - y0);
                for c in 0..s.c {
                    let mut v = 0.0;
                    for (yy, wy) in [(y0, 1.0 - ly), (y0 + 1.0, ly)] {
                        for (xx, wx) in [(x0, 1.0 - lx), (x0 + 1.0, lx)] {
                            if yy >= 0.0 && xx >= 0.0 && (yy as usize) < s.h && (xx as usize) < s.w
                            {
                                let q = x[((n * s.h + yy as usize) * s.w + xx as usize) * s.c + c];
                                v += wy * wx * qi.0 * (q as i32 - qi.1) as f64;
                            }
                        }
                    }
                    out.push(((v / qo.0).round() + qo.1 as f64).clamp(-128.0, 127.0) as i8);
                }
            }
        }
        out
    }

    #[test]
    fn within_one_lsb_of_float_bilinear() {
        let mut st = 99u64;
        let mut worst = 0i32;
        for case in 0..60 {
            let s = Nhwc::new(
                1 + case % 2,
                1 + (rng(&mut st) % 12) as usize,
                1 + (rng(&mut st) % 12) as usize,
                1 + case % 5,
            );
            let (oh, ow) = (
                1 + (rng(&mut st) % 7) as usize,
                1 + (rng(&mut st) % 7) as usize,
            );
            let ac = case % 3 != 0;
            let qi = (
                0.02 + (rng(&mut st) % 100) as f64 * 1e-3,
                (rng(&mut st) % 41) as i32 - 20,
            );
            let qo = (
                qi.0 * [0.5, 0.8, 1.0, 1.7, 2.5][case % 5],
                (rng(&mut st) % 41) as i32 - 20,
            );
            let x = data(s.len().unwrap(), case as u64 + 1);
            let grid: Vec<[GridCoord; 2]> = (0..s.n * oh * ow)
                .map(|_| {
                    let mut c = || GridCoord::from_bits(((rng(&mut st) % 160_000) as i32) - 80_000);
                    [c(), c()]
                })
                .collect();
            let p = ResampleParams::from_scales(qi, qo, ac).unwrap();
            let mut y = vec![0i8; s.n * oh * ow * s.c];
            resample_bilinear(&x, s, &grid, oh, ow, &p, &mut y).unwrap();
            let want = float_resample(&x, s, &grid, oh, ow, qi, qo, ac);
            for (a, b) in y.iter().zip(&want) {
                worst = worst.max((*a as i32 - *b as i32).abs());
            }
        }
        assert!(worst <= 1, "worst {worst} LSB");
    }

    #[test]
    fn bad_parameters() {
        let x = [0i8; 4];
        let s = Nhwc::new(1, 2, 2, 1);
        let p = ResampleParams::from_scales((0.1, 0), (0.1, 0), true).unwrap();
        let grid = [[g(0.0), g(0.0)]; 2];
        let mut y = [0i8; 2];
        assert!(matches!(
            resample_bilinear(&x, s, &grid[..1], 1, 2, &p, &mut y),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            resample_bilinear(&x, s, &grid, 1, 2, &p, &mut y[..1]),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            resample_bilinear(&x, s, &grid, 0, 2, &p, &mut y),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            resample_bilinear(&x, s, &grid, usize::MAX, 2, &p, &mut y),
            Err(Error::SizeOverflow(_))
        ));
        assert!(ResampleParams::from_scales((1e-6, 0), (1.0, 0), true).is_err());
        assert!(ResampleParams::from_scales((0.1, 0), (0.1, 128), true).is_err());
        assert!(pixel_to_normalized(1e9, 4, true).is_err());
    }
}
