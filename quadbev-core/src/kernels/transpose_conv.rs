//! Transposed 2D convolution (the lane head's x2 / x4 learned upsampling): int8 NHWC in and out,
//! int32 accumulation, per-output-channel requantization, fused clamp.
//!
//! # Weight layout
//!
//! OHWI, `[out_c][kh][kw][in_c]`, the same convention as [`super::conv`] (and TFLite's
//! `TRANSPOSE_CONV`). The kernel is not flipped: input pixel `(iy, ix)` adds
//! `w[oc][ky][kx][ic] * (x - zp)` to output `(iy * stride_h + ky - pad_top,
//! ix * stride_w + kx - pad_left)`. A PyTorch `ConvTranspose2d` weight `[in][out][kh][kw]`
//! becomes this layout by the permutation `(1, 2, 3, 0)`; its `padding = p` is `p` on all four
//! sides here and its `output_padding = q` adds `q` rows/columns by lowering `bottom`/`right`.
//!
//! Output size: `out_h = (h - 1) * stride_h + kh - pad_top - pad_bottom` (likewise the width),
//! which must be at least 1 and equal the caller's output shape. One group, dilation 1.
//!
//! Checks as for the convolution: zero sizes, zero point, weights in `[-127, 127]`,
//! `kh * kw * in_c <= MAX_KERNEL_DEPTH`, bias magnitude, buffer lengths.

use super::conv::{check_bias, check_weights, Padding, MAX_KERNEL_DEPTH};
use super::{Nhwc, Requant};
use crate::error::{check_len, checked_product, Error, Result};
use crate::fixed_point::requantize;

/// Parameters of a transposed convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TransposeConv2dParams {
    /// Kernel rows.
    pub kernel_h: usize,
    /// Kernel columns.
    pub kernel_w: usize,
    /// Vertical stride (upsampling factor).
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Rows/columns cropped from the full (uncropped) output on each side.
    pub padding: Padding,
    /// Input zero point, in `[-128, 127]`.
    pub input_zero_point: i32,
}

impl TransposeConv2dParams {
    /// `k x k` kernel with stride `s`, no padding, zero point 0.
    pub const fn new(k: usize, s: usize) -> Self {
        Self {
            kernel_h: k,
            kernel_w: k,
            stride_h: s,
            stride_w: s,
            padding: Padding::NONE,
            input_zero_point: 0,
        }
    }

    /// The output shape, every parameter checked.
    pub fn output_shape(&self, input: Nhwc, out_channels: usize) -> Result<Nhwc> {
        input.check_nonzero("transpose conv input shape")?;
        if out_channels == 0 {
            return Err(Error::ZeroDimension("transpose conv output channels"));
        }
        if self.kernel_h == 0 || self.kernel_w == 0 {
            return Err(Error::ZeroDimension("transpose conv kernel size"));
        }
        if self.stride_h == 0 || self.stride_w == 0 {
            return Err(Error::ZeroDimension("transpose conv stride"));
        }
        if !(-128..=127).contains(&self.input_zero_point) {
            return Err(Error::InvalidParameter(
                "transpose conv input zero point outside [-128, 127]",
            ));
        }
        let extent = |size: usize, k: usize, s: usize, a: usize, b: usize| -> Result<usize> {
            let full = (size - 1)
                .checked_mul(s)
                .and_then(|v| v.checked_add(k))
                .ok_or(Error::SizeOverflow("transpose conv output"))?;
            let crop = a
                .checked_add(b)
                .ok_or(Error::SizeOverflow("transpose conv padding"))?;
            if crop >= full {
                return Err(Error::InvalidParameter(
                    "transpose conv padding removes the whole output",
                ));
            }
            Ok(full - crop)
        };
        let p = &self.padding;
        let h = extent(input.h, self.kernel_h, self.stride_h, p.top, p.bottom)?;
        let w = extent(input.w, self.kernel_w, self.stride_w, p.left, p.right)?;
        let out = Nhwc::new(input.n, h, w, out_channels);
        out.len()?;
        Ok(out)
    }

    /// Checks shapes and buffers; returns the weights length.
    #[allow(clippy::too_many_arguments)]
    pub fn check(
        &self,
        input_shape: Nhwc,
        input: &[i8],
        weights: &[i8],
        bias: Option<&[i32]>,
        requant: &Requant<'_>,
        output_shape: Nhwc,
        output_len: usize,
    ) -> Result<()> {
        if self.output_shape(input_shape, output_shape.c)? != output_shape {
            return Err(Error::ShapeMismatch(
                "transpose conv output shape differs from the one the parameters give",
            ));
        }
        let depth = checked_product(
            &[self.kernel_h, self.kernel_w, input_shape.c],
            "transpose conv kernel depth",
        )?;
        if depth > MAX_KERNEL_DEPTH {
            return Err(Error::InvalidParameter(
                "transpose conv kernel depth exceeds MAX_KERNEL_DEPTH",
            ));
        }
        check_len("transpose conv input", input_shape.len()?, input.len())?;
        check_len("transpose conv output", output_shape.len()?, output_len)?;
        check_weights(
            weights,
            checked_product(&[output_shape.c, depth], "transpose conv weights")?,
        )?;
        check_bias(bias, output_shape.c)?;
        requant.check(output_shape.c)
    }
}

/// The plain reference transposed convolution: for each output element, the sum over every
/// `(iy, ix, ky, kx)` that maps onto it (see the module doc).
#[allow(clippy::too_many_arguments)]
pub fn transpose_conv2d_reference(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
) -> Result<()> {
    params.check(
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        output.len(),
    )?;
    let p = params;
    let (ih, iw, ic) = (input_shape.h, input_shape.w, input_shape.c);
    let (oh, ow, oc_n) = (output_shape.h, output_shape.w, output_shape.c);
    let zp = p.input_zero_point;
    let mut out_index = 0usize;
    for n in 0..input_shape.n {
        for oy in 0..oh {
            for ox in 0..ow {
                for oc in 0..oc_n {
                    let mut acc = 0i32;
                    for iy in 0..ih {
                        for ky in 0..p.kernel_h {
                            if iy * p.stride_h + ky != oy + p.padding.top {
                                continue;
                            }
                            for ix in 0..iw {
                                for kx in 0..p.kernel_w {
                                    if ix * p.stride_w + kx != ox + p.padding.left {
                                        continue;
                                    }
                                    let in_base = ((n * ih + iy) * iw + ix) * ic;
                                    let w_base = ((oc * p.kernel_h + ky) * p.kernel_w + kx) * ic;
                                    for ci in 0..ic {
                                        acc += (input[in_base + ci] as i32 - zp)
                                            * weights[w_base + ci] as i32;
                                    }
                                }
                            }
                        }
                    }
                    if let Some(b) = bias {
                        acc += b[oc];
                    }
                    output[out_index] = requantize(
                        acc,
                        requant.multipliers[oc],
                        requant.rounding,
                        requant.output_zero_point,
                        requant.clamp.min,
                        requant.clamp.max,
                    );
                    out_index += 1;
                }
            }
        }
    }
    Ok(())
}

/// Optimized portable transposed convolution, bit-exact with the reference: per output row
/// and column only the taps of its stride phase are visited (`ky = (oy + pad_top) mod
/// stride_h + j * stride_h`), and each tap is a contiguous channel-inner dot product that
/// LLVM vectorizes. Same checks and errors as the reference. (On x86-64 hosts
/// `kernels::x86_64::transpose_conv::transpose_conv2d` runs this body compiled with AVX2.)
#[allow(clippy::too_many_arguments)]
#[inline(always)] // so that the x86_64 AVX2 entry point compiles this body with AVX2
pub fn transpose_conv2d(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
) -> Result<()> {
    params.check(
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        output.len(),
    )?;
    let all = 0..input_shape.n * output_shape.h;
    transpose_conv2d_rows(
        params,
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        all,
        output,
    )
}

/// [`transpose_conv2d`] for the output rows `rows` only (global rows `n * out_h + oy`),
/// written to `output`, which holds exactly those rows: those rows' bytes of the whole
/// transposed convolution (the engine's workers run one range each). Same checks; a range
/// outside the output is an error.
#[allow(clippy::too_many_arguments)]
#[inline(always)] // so that the x86_64 AVX2 entry point compiles this body with AVX2
pub fn transpose_conv2d_rows(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
) -> Result<()> {
    let full = output_shape.len()?;
    params.check(
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        full,
    )?;
    let p = params;
    let (ih, iw, ic) = (input_shape.h, input_shape.w, input_shape.c);
    let (oh, ow, oc_n) = (output_shape.h, output_shape.w, output_shape.c);
    // `n * oh` rows of `ow * oc_n` bytes: the output's checked length.
    if rows.start > rows.end || rows.end > input_shape.n * oh {
        return Err(Error::InvalidParameter(
            "transpose conv output rows outside the output",
        ));
    }
    check_len(
        "transpose conv output rows",
        (rows.end - rows.start) * ow * oc_n,
        output.len(),
    )?;
    let zp = p.input_zero_point;
    let (kh, kw) = (p.kernel_h, p.kernel_w);
    let tap_len = kw * ic;
    let oc_len = kh * tap_len;
    for gr in rows.clone() {
        let (n, oy) = (gr / oh, gr % oh);
        let py = oy + p.padding.top;
        for ox in 0..ow {
            let px = ox + p.padding.left;
            let out_px = &mut output[((gr - rows.start) * ow + ox) * oc_n..][..oc_n];
            for (oc, out) in out_px.iter_mut().enumerate() {
                let w_oc = &weights[oc * oc_len..][..oc_len];
                let mut acc = 0i32;
                let mut ky = py % p.stride_h;
                while ky < kh && ky <= py {
                    let iy = (py - ky) / p.stride_h;
                    if iy < ih {
                        let mut kx = px % p.stride_w;
                        while kx < kw && kx <= px {
                            let ix = (px - kx) / p.stride_w;
                            if ix < iw {
                                let x = &input[((n * ih + iy) * iw + ix) * ic..][..ic];
                                let w = &w_oc[ky * tap_len + kx * ic..][..ic];
                                acc += dot_offset(x, w, zp);
                            }
                            kx += p.stride_w;
                        }
                    }
                    ky += p.stride_h;
                }
                if let Some(b) = bias {
                    acc += b[oc];
                }
                *out = requantize(
                    acc,
                    requant.multipliers[oc],
                    requant.rounding,
                    requant.output_zero_point,
                    requant.clamp.min,
                    requant.clamp.max,
                );
            }
        }
    }
    Ok(())
}

/// `sum((x - zp) * w)` over equal-length slices, written as a plain zip so it vectorizes.
/// Exact: the caller's depth bound keeps every partial sum within `i32`.
#[inline(always)]
pub(crate) fn dot_offset(x: &[i8], w: &[i8], zp: i32) -> i32 {
    let zp = zp as i16;
    x.iter()
        .zip(w)
        .map(|(&a, &b)| ((a as i16 - zp) as i32) * b as i32)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::Clamp;

    fn both(
        p: &TransposeConv2dParams,
        is: Nhwc,
        x: &[i8],
        w: &[i8],
        b: Option<&[i32]>,
        m: &[QuantizedMultiplier],
        os: Nhwc,
    ) -> Vec<i8> {
        let r = Requant {
            multipliers: m,
            output_zero_point: 0,
            clamp: Clamp::NONE,
            rounding: Rounding::Double,
        };
        let mut a = vec![0i8; os.len().unwrap()];
        let mut o = a.clone();
        transpose_conv2d_reference(p, is, x, w, b, &r, os, &mut a).unwrap();
        transpose_conv2d(p, is, x, w, b, &r, os, &mut o).unwrap();
        assert_eq!(a, o);
        a
    }

    #[test]
    fn stride_two_kernel_two_scatters_blocks() {
        // 2x2 input [1 2; 3 4], kernel 2x2 [1 2; 3 4], stride 2: the output 4x4 is the Kronecker
        // product: each input pixel v writes v * kernel into its own 2x2 block.
        let x = [1i8, 2, 3, 4];
        let w = [1i8, 2, 3, 4];
        let one = [QuantizedMultiplier::from_real(1.0).unwrap()];
        let p = TransposeConv2dParams::new(2, 2);
        let os = p.output_shape(Nhwc::new(1, 2, 2, 1), 1).unwrap();
        assert_eq!(os, Nhwc::new(1, 4, 4, 1));
        let out = both(&p, Nhwc::new(1, 2, 2, 1), &x, &w, None, &one, os);
        let mut want = [0i8; 16];
        for iy in 0..2 {
            for ix in 0..2 {
                for ky in 0..2 {
                    for kx in 0..2 {
                        want[(iy * 2 + ky) * 4 + ix * 2 + kx] = x[iy * 2 + ix] * w[ky * 2 + kx];
                    }
                }
            }
        }
        assert_eq!(out, want);
        assert_eq!(&out[..4], &[1, 2, 2, 4]);
    }

    #[test]
    fn stride_two_kernel_three_overlaps_and_padding() {
        // 1D-like: 1x2 input [1, 2], kernel 1x3 of ones, stride 2 along w: full output width
        // (2 - 1) * 2 + 3 = 5: [1, 1, 1 + 2, 2, 2]. Padding left 1, right 0 crops the first.
        let p = TransposeConv2dParams {
            kernel_h: 1,
            kernel_w: 3,
            stride_h: 1,
            stride_w: 2,
            padding: Padding::NONE,
            input_zero_point: -1,
        };
        // Zero point -1: x = 0 and 1 stand for 1 and 2.
        let x = [0i8, 1];
        let w = [1i8; 3];
        let one = [QuantizedMultiplier::from_real(1.0).unwrap()];
        let out = both(
            &p,
            Nhwc::new(1, 1, 2, 1),
            &x,
            &w,
            Some(&[10]),
            &one,
            Nhwc::new(1, 1, 5, 1),
        );
        assert_eq!(out, [11, 11, 13, 12, 12]);
        let pc = TransposeConv2dParams {
            padding: Padding {
                left: 1,
                ..Padding::NONE
            },
            ..p
        };
        let out = both(
            &pc,
            Nhwc::new(1, 1, 2, 1),
            &x,
            &w,
            Some(&[10]),
            &one,
            Nhwc::new(1, 1, 4, 1),
        );
        assert_eq!(out, [11, 13, 12, 12]);
    }

    #[test]
    fn stride_four_two_channels_in_and_out() {
        // 1x1 input of 2 channels (3, -2), kernel 4x4 stride 4: the output 4x4 per channel is
        // 3 * w[oc][..][0] - 2 * w[oc][..][1]. Output channel 0 weights (1, 1) everywhere,
        // channel 1 weights (ky, kx): 3 * ky - 2 * kx.
        let x = [3i8, -2];
        let mut w = [0i8; 2 * 16 * 2];
        for t in 0..16 {
            w[t * 2] = 1;
            w[t * 2 + 1] = 1;
            w[32 + t * 2] = (t / 4) as i8;
            w[32 + t * 2 + 1] = (t % 4) as i8;
        }
        let one = [QuantizedMultiplier::from_real(1.0).unwrap(); 2];
        let out = both(
            &TransposeConv2dParams::new(4, 4),
            Nhwc::new(1, 1, 1, 2),
            &x,
            &w,
            None,
            &one,
            Nhwc::new(1, 4, 4, 2),
        );
        for t in 0..16 {
            assert_eq!(out[t * 2], 1);
            assert_eq!(
                out[t * 2 + 1] as i32,
                3 * (t / 4) as i32 - 2 * (t % 4) as i32
            );
        }
    }

    #[test]
    fn bad_parameters_are_errors() {
        let r = Requant {
            multipliers: &[QuantizedMultiplier::ZERO],
            output_zero_point: 0,
            clamp: Clamp::NONE,
            rounding: Rounding::Double,
        };
        let x = [0i8; 4];
        let w = [0i8; 4];
        let is = Nhwc::new(1, 2, 2, 1);
        let os = Nhwc::new(1, 4, 4, 1);
        let mut out = [0i8; 16];
        let ok = TransposeConv2dParams::new(2, 2);
        assert!(transpose_conv2d_reference(&ok, is, &x, &w, None, &r, os, &mut out).is_ok());
        for p in [
            TransposeConv2dParams { stride_h: 0, ..ok },
            TransposeConv2dParams { kernel_w: 0, ..ok },
            TransposeConv2dParams {
                input_zero_point: -129,
                ..ok
            },
            TransposeConv2dParams {
                padding: Padding::same(2),
                ..ok
            },
            TransposeConv2dParams::new(2, 3),
        ] {
            assert!(transpose_conv2d_reference(&p, is, &x, &w, None, &r, os, &mut out).is_err());
            assert!(transpose_conv2d(&p, is, &x, &w, None, &r, os, &mut out).is_err());
        }
        assert!(transpose_conv2d(&ok, is, &x[..3], &w, None, &r, os, &mut out).is_err());
        assert!(transpose_conv2d(&ok, is, &x, &w, Some(&[]), &r, os, &mut out).is_err());
        assert!(transpose_conv2d(&ok, is, &x, &w, None, &r, os, &mut out[..15]).is_err());
        assert!(transpose_conv2d(&ok, is, &x, &[-128, 0, 0, 0], None, &r, os, &mut out).is_err());
    }
}
