//! Nearest and bilinear upsampling of int8 NHWC tensors by integer factors (reference).
//!
//! Input and output share one quantization (as TFLite's int8 resize ops require): a convex
//! combination of raw values is the raw value of the combination.
//!
//! # Coordinates (PyTorch `interpolate`)
//!
//! * Nearest: `src = floor(dst / f)`, PyTorch's `mode="nearest"` with an integer
//!   `scale_factor`.
//! * Bilinear, `align_corners = false`: `src = max(0, (dst + 0.5) / f - 0.5)`;
//!   `align_corners = true`: `src = dst * (in - 1) / (out - 1)` (0 when `out == 1`). Then
//!   `i0 = floor(src)`, `i1 = min(i0 + 1, in - 1)`, `lambda = src - i0`, PyTorch's
//!   `upsample_bilinear2d` rule.
//!
//! # Fixed point
//!
//! `src` is a rational number, computed exactly in integers. Each axis weight `lambda` is
//! rounded to Q11 (`round(lambda * 2^11)`, ties up; the other weight is `2^11 - w1`, so the pair
//! sums to exactly one); for x2 and x4 without `align_corners` the weights (`k / 8`) are exact.
//! The four product weights are Q22 and sum to exactly `2^22`; the accumulator
//! `sum w * x` is exact in `i32` (`|sum| <= 128 * 2^22 = 2^29`). The output is
//! `RoundingDivideByPOT(acc, 22)`: to nearest, ties away from zero. Error against a float
//! bilinear on the same values: 0 when the weights are exact, else at most
//! `0.5 + 2 * 2^-12 * 255 < 0.63` LSB.

use super::Nhwc;
use crate::error::{check_len, Error, Result};
use crate::fixed_point::rounding_divide_by_pot;

/// Fraction bits of one axis weight.
pub const AXIS_WEIGHT_BITS: u32 = 11;
/// Fraction bits of a product weight and of the accumulator.
pub const WEIGHT_BITS: u32 = 2 * AXIS_WEIGHT_BITS;
const ONE_AXIS: i32 = 1 << AXIS_WEIGHT_BITS;

/// Output shape of an upsampling by `(factor_h, factor_w)`, checked.
pub fn upsample_shape(input: Nhwc, factor_h: usize, factor_w: usize) -> Result<Nhwc> {
    input.check_nonzero("upsample input")?;
    if factor_h == 0 || factor_w == 0 {
        return Err(Error::ZeroDimension("upsample factor"));
    }
    let h = input
        .h
        .checked_mul(factor_h)
        .ok_or(Error::SizeOverflow("upsample rows"))?;
    let w = input
        .w
        .checked_mul(factor_w)
        .ok_or(Error::SizeOverflow("upsample columns"))?;
    // Coordinate arithmetic multiplies an output index by an input size in u64 and shifts a
    // remainder (< 2 * out) left by 12: output extents up to 2^31 keep both far from overflow.
    if h > i32::MAX as usize || w > i32::MAX as usize {
        return Err(Error::SizeOverflow("upsample output extent"));
    }
    let out = Nhwc::new(input.n, h, w, input.c);
    out.len()?;
    Ok(out)
}

/// One axis of a bilinear tap: the two source indices and the Q11 weight of the second.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tap {
    /// First source index.
    pub i0: usize,
    /// Second source index (`min(i0 + 1, in - 1)`).
    pub i1: usize,
    /// Weight of `i1` in Q11 (`[0, 2048]`); `i0` weighs `2048 - w1`.
    pub w1: i32,
}

/// The tap of output index `dst` along an axis of `input` source and `output` destination
/// elements (`output = input * factor <= 2^31 - 1`, validated by [`upsample_shape`]).
#[inline]
pub(crate) fn bilinear_tap(dst: usize, input: usize, output: usize, align_corners: bool) -> Tap {
    // input <= output < 2^31 (`upsample_shape`): every product below stays under 2^64.
    let (num, den) = if align_corners {
        if output <= 1 {
            (0u64, 1u64)
        } else {
            (dst as u64 * (input as u64 - 1), output as u64 - 1)
        }
    } else {
        // src = (2 dst + 1) * in / (2 out) - 1/2 = ((2 dst + 1) * in - out) / (2 out).
        let a = (2 * dst as u64 + 1) * input as u64;
        let b = output as u64;
        (a.saturating_sub(b), 2 * b) // negative src clamps to 0
    };
    let i0 = (num / den) as usize;
    let rem = num % den;
    // round(rem / den * 2^11), ties up.
    let w1 = ((rem << (AXIS_WEIGHT_BITS + 1)) + den) / (2 * den);
    let i0 = i0.min(input - 1);
    let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
    Tap {
        i0,
        i1,
        w1: w1 as i32,
    }
}

/// Nearest-neighbour upsampling by integer factors.
pub fn upsample_nearest(
    input: &[i8],
    shape: Nhwc,
    factor_h: usize,
    factor_w: usize,
    output: &mut [i8],
) -> Result<()> {
    let out = upsample_shape(shape, factor_h, factor_w)?;
    check_len("upsample input", shape.len()?, input.len())?;
    check_len("upsample output", out.len()?, output.len())?;
    let c = shape.c;
    for n in 0..out.n {
        for oy in 0..out.h {
            let y = oy / factor_h;
            for ox in 0..out.w {
                let x = ox / factor_w;
                let src = ((n * shape.h + y) * shape.w + x) * c;
                let dst = ((n * out.h + oy) * out.w + ox) * c;
                output[dst..dst + c].copy_from_slice(&input[src..src + c]);
            }
        }
    }
    Ok(())
}

/// Bilinear upsampling by integer factors, reference version (one output element at a time).
pub fn upsample_bilinear(
    input: &[i8],
    shape: Nhwc,
    factor_h: usize,
    factor_w: usize,
    align_corners: bool,
    output: &mut [i8],
) -> Result<()> {
    let out = upsample_shape(shape, factor_h, factor_w)?;
    check_len("upsample input", shape.len()?, input.len())?;
    check_len("upsample output", out.len()?, output.len())?;
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let at = |n: usize, y: usize, x: usize, ch: usize| input[((n * h + y) * w + x) * c + ch] as i32;
    let mut o = 0;
    for n in 0..out.n {
        for oy in 0..out.h {
            let ty = bilinear_tap(oy, h, out.h, align_corners);
            for ox in 0..out.w {
                let tx = bilinear_tap(ox, w, out.w, align_corners);
                for ch in 0..c {
                    let acc = (ONE_AXIS - ty.w1) * (ONE_AXIS - tx.w1) * at(n, ty.i0, tx.i0, ch)
                        + (ONE_AXIS - ty.w1) * tx.w1 * at(n, ty.i0, tx.i1, ch)
                        + ty.w1 * (ONE_AXIS - tx.w1) * at(n, ty.i1, tx.i0, ch)
                        + ty.w1 * tx.w1 * at(n, ty.i1, tx.i1, ch);
                    output[o] = rounding_divide_by_pot(acc, WEIGHT_BITS as i32) as i8;
                    o += 1;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PyTorch's bilinear upsampling in f64, rounded half away from zero.
    pub(crate) fn float_bilinear(x: &[i8], s: Nhwc, fh: usize, fw: usize, ac: bool) -> Vec<i8> {
        let (oh, ow) = (s.h * fh, s.w * fw);
        let src = |d: usize, i: usize, o: usize, f: usize| -> f64 {
            if ac {
                if o > 1 {
                    d as f64 * (i - 1) as f64 / (o - 1) as f64
                } else {
                    0.0
                }
            } else {
                ((d as f64 + 0.5) / f as f64 - 0.5).max(0.0)
            }
        };
        let mut out = Vec::new();
        for n in 0..s.n {
            for oy in 0..oh {
                let sy = src(oy, s.h, oh, fh);
                let y0 = (sy.floor() as usize).min(s.h - 1);
                let y1 = (y0 + 1).min(s.h - 1);
                let ly = sy - y0 as f64;
                for ox in 0..ow {
                    let sx = src(ox, s.w, ow, fw);
                    let x0 = (sx.floor() as usize).min(s.w - 1);
                    let x1 = (x0 + 1).min(s.w - 1);
                    let lx = sx - x0 as f64;
                    for c in 0..s.c {
                        let v =
                            |y: usize, xx: usize| x[((n * s.h + y) * s.w + xx) * s.c + c] as f64;
                        let f = (1.0 - ly) * ((1.0 - lx) * v(y0, x0) + lx * v(y0, x1))
                            + ly * ((1.0 - lx) * v(y1, x0) + lx * v(y1, x1));
                        out.push(f.round() as i8);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn bilinear_x2_hand_worked() {
        // 1x1x2x1 [0, 100] -> x2 along w (factor_h 1): align_corners false, src x =
        // (d + 0.5) / 2 - 0.5 = [-0.25 -> 0, 0.25, 0.75, 1.25 -> i0 = 1]: [0, 25, 75, 100].
        let x = [0i8, 100];
        let mut y = [0i8; 4];
        upsample_bilinear(&x, Nhwc::new(1, 1, 2, 1), 1, 2, false, &mut y).unwrap();
        assert_eq!(y, [0, 25, 75, 100]);
        // align_corners true: src = d * 1 / 3: [0, 33.3, 66.7, 100] -> [0, 33, 67, 100].
        upsample_bilinear(&x, Nhwc::new(1, 1, 2, 1), 1, 2, true, &mut y).unwrap();
        assert_eq!(y, [0, 33, 67, 100]);
        // Ties away from zero: [-1, 0] x2 -> [-1, -0.75, -0.25, 0] -> [-1, -1, 0, 0];
        // [1, 2]: [1, 1.25, 1.75, 2] -> [1, 1, 2, 2]; [1, 3] -> [1, 1.5 -> 2, 2.5 -> 3, 3].
        let x = [1i8, 3];
        upsample_bilinear(&x, Nhwc::new(1, 1, 2, 1), 1, 2, false, &mut y).unwrap();
        assert_eq!(y, [1, 2, 3, 3]);
        let x = [-1i8, -3];
        upsample_bilinear(&x, Nhwc::new(1, 1, 2, 1), 1, 2, false, &mut y).unwrap();
        assert_eq!(y, [-1, -2, -3, -3]);
    }

    #[test]
    fn taps_match_pytorch_rules() {
        // x4, in 3, out 12, align_corners false: src = (d + 0.5) / 4 - 0.5.
        for d in 0..12 {
            let s = ((d as f64 + 0.5) / 4.0 - 0.5).max(0.0);
            let t = bilinear_tap(d, 3, 12, false);
            assert_eq!(t.i0, (s.floor() as usize).min(2));
            assert_eq!(t.w1 as f64, (s - s.floor()) * 2048.0, "d = {d}");
        }
        // align_corners true, in 5 out 20: src = d * 4 / 19.
        for d in 0..20 {
            let s = d as f64 * 4.0 / 19.0;
            let t = bilinear_tap(d, 5, 20, true);
            assert_eq!(t.i0, s.floor() as usize);
            assert!((t.w1 as f64 - (s - s.floor()) * 2048.0).abs() <= 0.5);
        }
        assert_eq!(
            bilinear_tap(19, 5, 20, true),
            Tap {
                i0: 4,
                i1: 4,
                w1: 0
            }
        );
    }

    #[test]
    fn bilinear_matches_float_exactly_for_x2_x4_and_within_one_lsb_aligned() {
        let s = Nhwc::new(2, 3, 4, 3);
        let x: Vec<i8> = (0..s.len().unwrap())
            .map(|i| ((i * 97 + 13) % 256) as u8 as i8)
            .collect();
        for f in [2usize, 4] {
            let mut y = vec![0i8; s.len().unwrap() * f * f];
            upsample_bilinear(&x, s, f, f, false, &mut y).unwrap();
            assert_eq!(y, float_bilinear(&x, s, f, f, false), "x{f}");
            upsample_bilinear(&x, s, f, f, true, &mut y).unwrap();
            let want = float_bilinear(&x, s, f, f, true);
            let err = y
                .iter()
                .zip(&want)
                .map(|(a, b)| (*a as i32 - *b as i32).abs())
                .max();
            assert!(err <= Some(1), "x{f} align_corners: {err:?}");
        }
    }

    #[test]
    fn nearest_repeats() {
        let x = [1i8, 2, 3, 4, 5, 6]; // 1x1x3x2
        let mut y = [0i8; 24];
        upsample_nearest(&x, Nhwc::new(1, 1, 3, 2), 2, 2, &mut y).unwrap();
        let row = [1, 2, 1, 2, 3, 4, 3, 4, 5, 6, 5, 6];
        assert_eq!(&y[..12], &row);
        assert_eq!(&y[12..], &row);
        // General factors: out[y][x] = in[y / fh][x / fw].
        let s = Nhwc::new(2, 3, 2, 3);
        let x: Vec<i8> = (0..s.len().unwrap()).map(|i| i as i8 - 20).collect();
        for (fh, fw) in [(4, 4), (3, 1), (1, 5)] {
            let mut y = vec![0i8; x.len() * fh * fw];
            upsample_nearest(&x, s, fh, fw, &mut y).unwrap();
            let (oh, ow) = (s.h * fh, s.w * fw);
            for (i, v) in y.iter().enumerate() {
                let (c, ox, oy, n) = (i % 3, (i / 3) % ow, (i / 3 / ow) % oh, i / 3 / ow / oh);
                assert_eq!(*v, x[((n * s.h + oy / fh) * s.w + ox / fw) * 3 + c]);
            }
        }
    }

    #[test]
    fn bad_parameters() {
        let x = [0i8; 4];
        let mut y = [0i8; 16];
        let s = Nhwc::new(1, 2, 2, 1);
        assert!(matches!(
            upsample_nearest(&x, s, 0, 2, &mut y),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            upsample_bilinear(&x, s, 2, 2, false, &mut y[..15]),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            upsample_bilinear(&x[..3], s, 2, 2, false, &mut y),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            upsample_bilinear(&x, Nhwc::new(1, 2, 2, 1), usize::MAX, 2, false, &mut y),
            Err(Error::SizeOverflow(_))
        ));
        assert!(matches!(
            upsample_bilinear(&x, Nhwc::new(1, 0, 2, 1), 2, 2, true, &mut y),
            Err(Error::ZeroDimension(_))
        ));
    }
}
