//! Max pool and average pool over int8 NHWC tensors (reference versions).
//!
//! Input and output share one quantization (scale and zero point), as TFLite requires for its
//! int8 pooling: max commutes with the affine map, and the average of the raw values is the
//! raw value of the average. Padding is explicit and may be asymmetric; padded positions never
//! take part (they are not `-inf` for max nor zero for average: the average divides by the
//! number of *valid* input positions in the window, TFLite's `filter_count`). Each padding must
//! be smaller than the kernel along its axis, so every window holds at least one valid input.
//!
//! Average rounding follows TFLite's int8 reference: `sum > 0 ? (sum + n/2) / n : (sum - n/2) /
//! n` with truncating division, i.e. to nearest with ties away from zero. The result (and the
//! max) is then clamped to the fused [`Clamp`].
//!
//! Max pool 3x3, stride 1, padding 1 is the detection decoder's peak test (a heatmap cell is a
//! peak when it equals its pooled value).

use super::{Clamp, Nhwc};
use crate::error::{check_len, Error, Result};

/// Window, stride, explicit padding and fused clamp of a pooling layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoolParams {
    /// Window rows.
    pub kernel_h: usize,
    /// Window columns.
    pub kernel_w: usize,
    /// Row stride.
    pub stride_h: usize,
    /// Column stride.
    pub stride_w: usize,
    /// Padding rows above the input (must be `< kernel_h`).
    pub pad_top: usize,
    /// Padding rows below the input (must be `< kernel_h`).
    pub pad_bottom: usize,
    /// Padding columns left of the input (must be `< kernel_w`).
    pub pad_left: usize,
    /// Padding columns right of the input (must be `< kernel_w`).
    pub pad_right: usize,
    /// Fused activation in the (shared) quantized domain.
    pub clamp: Clamp,
}

impl PoolParams {
    /// A square `k x k` window with stride `s` and padding `p` on every side, no clamp.
    pub const fn square(k: usize, s: usize, p: usize) -> Self {
        Self {
            kernel_h: k,
            kernel_w: k,
            stride_h: s,
            stride_w: s,
            pad_top: p,
            pad_bottom: p,
            pad_left: p,
            pad_right: p,
            clamp: Clamp::NONE,
        }
    }

    /// The peak test of the detection decoder: 3x3, stride 1, padding 1.
    pub const PEAK_3X3: Self = Self::square(3, 1, 1);

    /// Validates the parameters against `input` and returns the output shape.
    pub fn output_shape(&self, input: Nhwc) -> Result<Nhwc> {
        input.check_nonzero("pool input")?;
        if self.kernel_h == 0 || self.kernel_w == 0 {
            return Err(Error::ZeroDimension("pool kernel"));
        }
        if self.stride_h == 0 || self.stride_w == 0 {
            return Err(Error::ZeroDimension("pool stride"));
        }
        if self.pad_top >= self.kernel_h
            || self.pad_bottom >= self.kernel_h
            || self.pad_left >= self.kernel_w
            || self.pad_right >= self.kernel_w
        {
            return Err(Error::InvalidParameter("pool padding must be < kernel"));
        }
        self.clamp.check()?;
        let oh = out_dim(
            input.h,
            self.pad_top,
            self.pad_bottom,
            self.kernel_h,
            self.stride_h,
        )?;
        let ow = out_dim(
            input.w,
            self.pad_left,
            self.pad_right,
            self.kernel_w,
            self.stride_w,
        )?;
        let out = Nhwc::new(input.n, oh, ow, input.c);
        out.len()?;
        Ok(out)
    }
}

/// `(in + pad_a + pad_b - k) / stride + 1`, checked.
fn out_dim(input: usize, pad_a: usize, pad_b: usize, k: usize, stride: usize) -> Result<usize> {
    let padded = input
        .checked_add(pad_a)
        .and_then(|v| v.checked_add(pad_b))
        .ok_or(Error::SizeOverflow("padded pool input"))?;
    if padded < k {
        return Err(Error::ShapeMismatch("pool window larger than padded input"));
    }
    Ok((padded - k) / stride + 1)
}

/// Checks parameters and buffers; returns the output shape.
pub(crate) fn check_pool(
    input: &[i8],
    shape: Nhwc,
    params: &PoolParams,
    output: &[i8],
) -> Result<Nhwc> {
    let out = params.output_shape(shape)?;
    check_len("pool input", shape.len()?, input.len())?;
    check_len("pool output", out.len()?, output.len())?;
    Ok(out)
}

/// Valid input range `[lo, hi)` of the window starting at `o * stride - pad`.
#[inline]
pub(crate) fn window(o: usize, stride: usize, pad: usize, k: usize, size: usize) -> (usize, usize) {
    // o * stride <= padded - k < usize::MAX, checked by `output_shape`.
    let start = o * stride;
    let lo = start.saturating_sub(pad);
    let hi = (start + k - pad).min(size);
    (lo, hi)
}

/// Max pool, reference version. `input` has `shape`; `output` has `params.output_shape(shape)`.
pub fn max_pool(input: &[i8], shape: Nhwc, params: &PoolParams, output: &mut [i8]) -> Result<()> {
    let out = check_pool(input, shape, params, output)?;
    pool_ref(input, shape, params, out, output, |vals| {
        vals.fold(i8::MIN as i32, |m, v| m.max(v as i32))
    })
}

/// Average pool, reference version; divides by the count of valid (unpadded) positions and rounds
/// to nearest, ties away from zero.
pub fn avg_pool(input: &[i8], shape: Nhwc, params: &PoolParams, output: &mut [i8]) -> Result<()> {
    let out = check_pool(input, shape, params, output)?;
    pool_ref(input, shape, params, out, output, |vals| {
        let (sum, count) = vals.fold((0i32, 0i32), |(s, n), v| (s + v as i32, n + 1));
        rounded_average(sum, count)
    })
}

/// `sum / count` rounded to nearest, ties away from zero (TFLite's int8 average pool rule).
/// `count > 0`.
#[inline]
pub(crate) fn rounded_average(sum: i32, count: i32) -> i32 {
    if sum > 0 {
        (sum + count / 2) / count
    } else {
        (sum - count / 2) / count
    }
}

fn pool_ref(
    input: &[i8],
    shape: Nhwc,
    p: &PoolParams,
    out: Nhwc,
    output: &mut [i8],
    reduce: impl Fn(&mut dyn Iterator<Item = i8>) -> i32,
) -> Result<()> {
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let mut o = 0usize;
    for n in 0..out.n {
        for oy in 0..out.h {
            let (y0, y1) = window(oy, p.stride_h, p.pad_top, p.kernel_h, h);
            for ox in 0..out.w {
                let (x0, x1) = window(ox, p.stride_w, p.pad_left, p.kernel_w, w);
                for ch in 0..c {
                    let mut vals = (y0..y1)
                        .flat_map(|y| (x0..x1).map(move |x| input[((n * h + y) * w + x) * c + ch]));
                    let v = reduce(&mut vals);
                    output[o] = v.clamp(p.clamp.min as i32, p.clamp.max as i32) as i8;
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

    #[test]
    fn max_pool_3x3_peak_on_hand_worked_map() {
        // 3x3 single-channel map; with 3x3/1/1 each output is the max over its clipped
        // neighbourhood.
        let x: [i8; 9] = [1, 5, 2, -7, 3, 9, 4, -128, 0];
        let mut y = [0i8; 9];
        max_pool(&x, Nhwc::new(1, 3, 3, 1), &PoolParams::PEAK_3X3, &mut y).unwrap();
        // (0,0): {1,5,-7,3} -> 5; (0,1): {1,5,2,-7,3,9} -> 9; (0,2): {5,2,3,9} -> 9;
        // (1,0): {1,5,-7,3,4,-128} -> 5; (1,1): all -> 9; (1,2): 9;
        // (2,0): {-7,3,4,-128} -> 4; (2,1): {-7,3,9,4,-128,0} -> 9; (2,2): {3,9,-128,0} -> 9.
        assert_eq!(y, [5, 9, 9, 5, 9, 9, 4, 9, 9]);
        // Peaks: cells equal to their pooled value: 9 at (1,2) and 4 at (2,0) (its clipped
        // neighbourhood is {-7, 3, 4, -128}); 5 at (0,1) is not, it sees the 9.
        let peaks: Vec<usize> = (0..9).filter(|&i| x[i] == y[i]).collect();
        assert_eq!(peaks, vec![5, 6]);
    }

    #[test]
    fn max_pool_channels_are_independent_and_clamped() {
        // 1x2x2x2, 2x2 window stride 2, no pad -> 1x1x1x2.
        let x: [i8; 8] = [10, -3, 20, -4, 30, -5, -40, -6];
        let mut y = [0i8; 2];
        let mut p = PoolParams::square(2, 2, 0);
        max_pool(&x, Nhwc::new(1, 2, 2, 2), &p, &mut y).unwrap();
        assert_eq!(y, [30, -3]);
        p.clamp = Clamp { min: 0, max: 25 };
        max_pool(&x, Nhwc::new(1, 2, 2, 2), &p, &mut y).unwrap();
        assert_eq!(y, [25, 0]);
    }

    #[test]
    fn avg_pool_excludes_padding_and_rounds_half_away() {
        // 1x2x2x1 [[1, 2], [4, 8]], 2x2 window, stride 1, pad 1 on every side -> 3x3.
        let x: [i8; 4] = [1, 2, 4, 8];
        let mut y = [0i8; 9];
        avg_pool(
            &x,
            Nhwc::new(1, 2, 2, 1),
            &PoolParams::square(2, 1, 1),
            &mut y,
        )
        .unwrap();
        // Windows (valid elements): corners one element each; edges two; centre four.
        // (0,1): (1+2)/2 = 1.5 -> 2; (1,0): (1+4)/2 = 2.5 -> 3; (1,1): 15/4 = 3.75 -> 4;
        // (1,2): (2+8)/2 = 5; (2,1): (4+8)/2 = 6.
        assert_eq!(y, [1, 2, 2, 3, 4, 5, 4, 6, 8]);
        let neg: [i8; 4] = [-1, -2, -4, -8];
        avg_pool(
            &neg,
            Nhwc::new(1, 2, 2, 1),
            &PoolParams::square(2, 1, 1),
            &mut y,
        )
        .unwrap();
        assert_eq!(y, [-1, -2, -2, -3, -4, -5, -4, -6, -8]);
    }

    #[test]
    fn rounded_average_table() {
        for (s, n, want) in [
            (3, 2, 2),
            (-3, 2, -2),
            (5, 4, 1),
            (-5, 4, -1),
            (6, 4, 2),
            (-6, 4, -2),
            (0, 3, 0),
            (7, 7, 1),
            (-383, 3, -128),
        ] {
            assert_eq!(rounded_average(s, n), want, "{s}/{n}");
        }
    }

    #[test]
    fn asymmetric_padding_and_stride_shape() {
        let p = PoolParams {
            kernel_h: 3,
            kernel_w: 2,
            stride_h: 2,
            stride_w: 3,
            pad_top: 0,
            pad_bottom: 2,
            pad_left: 1,
            pad_right: 0,
            clamp: Clamp::NONE,
        };
        // h: (5 + 0 + 2 - 3) / 2 + 1 = 3; w: (7 + 1 + 0 - 2) / 3 + 1 = 3.
        assert_eq!(
            p.output_shape(Nhwc::new(2, 5, 7, 4)).unwrap(),
            Nhwc::new(2, 3, 3, 4)
        );
    }

    #[test]
    fn bad_parameters_are_errors() {
        let x = [0i8; 16];
        let mut y = [0i8; 16];
        let s = Nhwc::new(1, 4, 4, 1);
        let mut p = PoolParams::square(3, 1, 1);
        p.stride_w = 0;
        assert_eq!(
            max_pool(&x, s, &p, &mut y),
            Err(Error::ZeroDimension("pool stride"))
        );
        let p = PoolParams::square(3, 1, 3);
        assert!(matches!(
            avg_pool(&x, s, &p, &mut y),
            Err(Error::InvalidParameter(_))
        ));
        let p = PoolParams::square(3, 1, 1);
        assert!(matches!(
            max_pool(&x, s, &p, &mut y[..15]),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            max_pool(&x[..3], s, &p, &mut y),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            max_pool(&x, Nhwc::new(1, 4, 4, 0), &p, &mut y),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            max_pool(&x, Nhwc::new(usize::MAX, 4, 4, 2), &p, &mut y),
            Err(Error::SizeOverflow(_))
        ));
        let p = PoolParams::square(5, 1, 0);
        assert!(matches!(
            max_pool(&x, s, &p, &mut y),
            Err(Error::ShapeMismatch(_))
        ));
    }
}
