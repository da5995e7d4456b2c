//! Reference 2D convolution: int8 NHWC activations, OHWI int8 weights, int32 accumulation,
//! per-output-channel requantization and a fused clamp.
//!
//! # Semantics
//!
//! For output `(n, oy, ox, oc)` with `g = oc / (out_c / groups)`:
//!
//! ```text
//! acc = sum over ky, kx, ci of (x[n, iy, ix, g * cin_g + ci] - input_zero_point) * w[oc][ky][kx][ci]
//!       where iy = oy * stride_h + ky * dilation_h - pad_top,
//!             ix = ox * stride_w + kx * dilation_w - pad_left,
//!       and taps outside the input contribute 0 (the padding holds the zero point);
//! out = clamp(requantize(acc + bias[oc]))
//! ```
//!
//! The output is `out_h = (h + pad_top + pad_bottom - ((kh - 1) * dilation_h + 1)) / stride_h + 1`
//! (and the same for the width); the caller's output shape must be exactly that.
//!
//! # Preconditions checked on every call ([`Conv2dParams::geometry`], [`check_operands`])
//!
//! * non-zero kernel, stride, dilation, groups and channels; channels divisible by groups;
//!   the dilated kernel fits in the padded input; every size product fits `usize`;
//! * input zero point in `[-128, 127]`; weights in `[-127, 127]` (symmetric int8, the
//!   quantization contract; `-128` is rejected, which is what lets the optimized paths stay exact);
//! * kernel depth `kh * kw * cin_g <= MAX_KERNEL_DEPTH` and `|bias| <= MAX_ABS_BIAS`, so that
//!   `acc + bias` cannot overflow `i32` for any data: every path, reference or optimized, adds
//!   with plain `i32` arithmetic and gets the same exact value;
//! * buffer lengths match the shapes.

use super::{Nhwc, Requant};
use crate::error::{check_len, checked_product, Error, Result};
use crate::fixed_point::requantize;

/// Largest `kh * kw * in_c / groups`: `MAX_KERNEL_DEPTH * 255 * 127 <= 2^30`, so an
/// accumulator stays within `[-2^30, 2^30]` (3x3x3640; the network's widest is 3x3x512).
pub const MAX_KERNEL_DEPTH: usize = (1 << 30) / (255 * 127);
/// Largest bias magnitude, `2^30`: with the depth bound, `acc + bias` fits `i32`.
pub const MAX_ABS_BIAS: i32 = 1 << 30;

/// Explicit padding on the four sides (may be asymmetric).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Padding {
    /// Rows added above.
    pub top: usize,
    /// Rows added below.
    pub bottom: usize,
    /// Columns added on the left.
    pub left: usize,
    /// Columns added on the right.
    pub right: usize,
}

impl Padding {
    /// No padding.
    pub const NONE: Self = Self::same(0);

    /// The same padding on all four sides.
    pub const fn same(p: usize) -> Self {
        Self {
            top: p,
            bottom: p,
            left: p,
            right: p,
        }
    }
}

/// Parameters of a 2D convolution (the weights' output-channel count is the output's `c`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Conv2dParams {
    /// Kernel rows.
    pub kernel_h: usize,
    /// Kernel columns.
    pub kernel_w: usize,
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Vertical dilation (1 = dense).
    pub dilation_h: usize,
    /// Horizontal dilation (1 = dense).
    pub dilation_w: usize,
    /// Explicit padding.
    pub padding: Padding,
    /// Channel groups: 1 standard, `in_c` (with `out_c = in_c`) depthwise, else grouped.
    pub groups: usize,
    /// Zero point of the input, in `[-128, 127]`.
    pub input_zero_point: i32,
}

impl Conv2dParams {
    /// A dense `k x k` convolution with stride 1, no padding, one group, zero point 0.
    pub const fn square(k: usize) -> Self {
        Self {
            kernel_h: k,
            kernel_w: k,
            stride_h: 1,
            stride_w: 1,
            dilation_h: 1,
            dilation_w: 1,
            padding: Padding::NONE,
            groups: 1,
            input_zero_point: 0,
        }
    }

    /// The output shape for `input` and `out_channels`, with every parameter checked.
    pub fn output_shape(&self, input: Nhwc, out_channels: usize) -> Result<Nhwc> {
        input.check_nonzero("conv input shape")?;
        if out_channels == 0 {
            return Err(Error::ZeroDimension("conv output channels"));
        }
        if self.kernel_h == 0 || self.kernel_w == 0 {
            return Err(Error::ZeroDimension("conv kernel size"));
        }
        if self.stride_h == 0 || self.stride_w == 0 {
            return Err(Error::ZeroDimension("conv stride"));
        }
        if self.dilation_h == 0 || self.dilation_w == 0 {
            return Err(Error::ZeroDimension("conv dilation"));
        }
        if self.groups == 0 {
            return Err(Error::ZeroDimension("conv groups"));
        }
        if !input.c.is_multiple_of(self.groups) || !out_channels.is_multiple_of(self.groups) {
            return Err(Error::InvalidParameter(
                "conv channels not divisible by groups",
            ));
        }
        if !(-128..=127).contains(&self.input_zero_point) {
            return Err(Error::InvalidParameter(
                "conv input zero point outside [-128, 127]",
            ));
        }
        let h = output_extent(
            input.h,
            self.padding.top,
            self.padding.bottom,
            self.kernel_h,
            self.dilation_h,
            self.stride_h,
        )?;
        let w = output_extent(
            input.w,
            self.padding.left,
            self.padding.right,
            self.kernel_w,
            self.dilation_w,
            self.stride_w,
        )?;
        let out = Nhwc::new(input.n, h, w, out_channels);
        out.len()?;
        Ok(out)
    }

    /// Checks the parameters against the caller's input and output shapes and returns the
    /// derived sizes every implementation uses.
    pub fn geometry(&self, input: Nhwc, output: Nhwc) -> Result<ConvGeometry> {
        let expected = self.output_shape(input, output.c)?;
        if expected != output {
            return Err(Error::ShapeMismatch(
                "conv output shape differs from the one the parameters give",
            ));
        }
        let in_per_group = input.c / self.groups;
        let out_per_group = output.c / self.groups;
        let depth = checked_product(
            &[self.kernel_h, self.kernel_w, in_per_group],
            "conv kernel depth",
        )?;
        if depth > MAX_KERNEL_DEPTH {
            return Err(Error::InvalidParameter(
                "conv kernel depth exceeds MAX_KERNEL_DEPTH",
            ));
        }
        let weights_len = checked_product(&[output.c, depth], "conv weights")?;
        Ok(ConvGeometry {
            params: *self,
            input,
            output,
            input_len: input.len()?,
            output_len: output.len()?,
            in_per_group,
            out_per_group,
            depth,
            weights_len,
        })
    }
}

/// `(size + pad_a + pad_b - ((k - 1) * dilation + 1)) / stride + 1`, checked.
pub(crate) fn output_extent(
    size: usize,
    pad_a: usize,
    pad_b: usize,
    k: usize,
    dilation: usize,
    stride: usize,
) -> Result<usize> {
    let padded = size
        .checked_add(pad_a)
        .and_then(|v| v.checked_add(pad_b))
        .ok_or(Error::SizeOverflow("conv padded input"))?;
    let span = (k - 1)
        .checked_mul(dilation)
        .and_then(|v| v.checked_add(1))
        .ok_or(Error::SizeOverflow("conv dilated kernel"))?;
    if span > padded {
        return Err(Error::InvalidParameter(
            "conv kernel larger than the padded input",
        ));
    }
    Ok((padded - span) / stride + 1)
}

/// Sizes derived from validated parameters and shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvGeometry {
    /// The parameters.
    pub params: Conv2dParams,
    /// Input shape.
    pub input: Nhwc,
    /// Output shape.
    pub output: Nhwc,
    /// Input elements.
    pub input_len: usize,
    /// Output elements.
    pub output_len: usize,
    /// Input channels per group.
    pub in_per_group: usize,
    /// Output channels per group.
    pub out_per_group: usize,
    /// `kh * kw * in_per_group`: products per output element.
    pub depth: usize,
    /// Weight elements, `out_c * depth`.
    pub weights_len: usize,
}

/// Checks the buffers of a convolution against its geometry: input and output lengths, OHWI
/// weights length and range `[-127, 127]`, bias length and range, requantization.
pub fn check_operands(
    geom: &ConvGeometry,
    input_len: usize,
    weights: Option<&[i8]>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_len: usize,
) -> Result<()> {
    check_len("conv input", geom.input_len, input_len)?;
    check_len("conv output", geom.output_len, output_len)?;
    if let Some(w) = weights {
        check_weights(w, geom.weights_len)?;
    }
    check_bias(bias, geom.output.c)?;
    requant.check(geom.output.c)
}

/// Checks a weight slice's length and that every weight is in `[-127, 127]`.
pub(crate) fn check_weights(weights: &[i8], len: usize) -> Result<()> {
    check_len("weights", len, weights.len())?;
    if weights.contains(&i8::MIN) {
        return Err(Error::InvalidParameter(
            "weight -128 (weights are [-127, 127])",
        ));
    }
    Ok(())
}

/// Checks an optional bias: one per output channel, magnitude at most [`MAX_ABS_BIAS`].
pub(crate) fn check_bias(bias: Option<&[i32]>, channels: usize) -> Result<()> {
    if let Some(b) = bias {
        check_len("bias", channels, b.len())?;
        if b.iter().any(|v| v.unsigned_abs() > MAX_ABS_BIAS as u32) {
            return Err(Error::InvalidParameter("bias magnitude above MAX_ABS_BIAS"));
        }
    }
    Ok(())
}

/// The plain reference convolution (see the module doc for the semantics and checks).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_reference(
    params: &Conv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
) -> Result<()> {
    let g = params.geometry(input_shape, output_shape)?;
    check_operands(&g, input.len(), Some(weights), bias, requant, output.len())?;
    let p = &g.params;
    let (ih, iw, ic) = (g.input.h, g.input.w, g.input.c);
    let (oh, ow, oc_n) = (g.output.h, g.output.w, g.output.c);
    let zp = p.input_zero_point;
    let mut out_index = 0usize;
    for n in 0..g.input.n {
        for oy in 0..oh {
            for ox in 0..ow {
                for oc in 0..oc_n {
                    let group = oc / g.out_per_group;
                    let mut acc = 0i32;
                    for ky in 0..p.kernel_h {
                        // Padded-coordinate row; below pad_top or past the input it is padding.
                        let py = oy * p.stride_h + ky * p.dilation_h;
                        if py < p.padding.top || py - p.padding.top >= ih {
                            continue;
                        }
                        let iy = py - p.padding.top;
                        for kx in 0..p.kernel_w {
                            let px = ox * p.stride_w + kx * p.dilation_w;
                            if px < p.padding.left || px - p.padding.left >= iw {
                                continue;
                            }
                            let ix = px - p.padding.left;
                            let in_base = ((n * ih + iy) * iw + ix) * ic + group * g.in_per_group;
                            let w_base =
                                ((oc * p.kernel_h + ky) * p.kernel_w + kx) * g.in_per_group;
                            for ci in 0..g.in_per_group {
                                let x = input[in_base + ci] as i32 - zp;
                                acc += x * weights[w_base + ci] as i32;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::Clamp;

    /// Requantization multipliers of exactly 1 (significand 2^30, shift 1).
    fn unit(n: usize) -> [QuantizedMultiplier; 8] {
        assert!(n <= 8);
        [QuantizedMultiplier::from_real(1.0).unwrap(); 8]
    }

    fn rq(m: &[QuantizedMultiplier], ozp: i32, clamp: Clamp) -> Requant<'_> {
        Requant {
            multipliers: m,
            output_zero_point: ozp,
            clamp,
            rounding: Rounding::Double,
        }
    }

    #[test]
    fn one_channel_3x3_on_4x4_by_hand() {
        // x = 1..16 row-major on a 4x4, 3x3 kernel w = [1 0 -1; 2 0 -2; 1 0 -1] (Sobel x),
        // no padding: 2x2 output. Each output is sum(left column) - sum(right column) with
        // the middle row doubled: left - right = -2 per row (1 - 3), weighted 1 + 2 + 1 = 4:
        // every output is -8.
        let x: [i8; 16] = core::array::from_fn(|i| i as i8 + 1);
        let w: [i8; 9] = [1, 0, -1, 2, 0, -2, 1, 0, -1];
        let m = unit(1);
        let mut out = [0i8; 4];
        conv2d_reference(
            &Conv2dParams::square(3),
            Nhwc::new(1, 4, 4, 1),
            &x,
            &w,
            None,
            &rq(&m[..1], 0, Clamp::NONE),
            Nhwc::new(1, 2, 2, 1),
            &mut out,
        )
        .unwrap();
        assert_eq!(out, [-8; 4]);

        // All-ones kernel, padding 1, zero point 3, bias 5, output zero point -1:
        // out(y, x) = sum over the 3x3 window inside the image of (x - 3) + 5 - 1.
        let ones = [1i8; 9];
        let params = Conv2dParams {
            padding: Padding::same(1),
            input_zero_point: 3,
            ..Conv2dParams::square(3)
        };
        let mut out = [0i8; 16];
        conv2d_reference(
            &params,
            Nhwc::new(1, 4, 4, 1),
            &x,
            &ones,
            Some(&[5]),
            &rq(&m[..1], -1, Clamp::NONE),
            Nhwc::new(1, 4, 4, 1),
            &mut out,
        )
        .unwrap();
        for y in 0..4i32 {
            for xx in 0..4i32 {
                let mut s = 0;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (yy, xk) = (y + dy, xx + dx);
                        if (0..4).contains(&yy) && (0..4).contains(&xk) {
                            s += (yy * 4 + xk + 1) - 3;
                        }
                    }
                }
                assert_eq!(out[(y * 4 + xx) as usize] as i32, s + 5 - 1, "{y} {xx}");
            }
        }
        // Corner (0, 0): window {1, 2, 5, 6} - 4 * 3 = 2, + 4 = 6.
        assert_eq!(out[0], 6);
    }

    #[test]
    fn depthwise_two_channels() {
        // 2 channels on 3x3, depthwise 3x3 (groups = 2), no padding: one pixel per channel.
        // Channel 0 holds 1..9, channel 1 holds 10 * (1..9); weights: channel 0 all 1,
        // channel 1 the centre only, = 2. Outputs: 45 and 2 * 50 = 100 (requant x0.5: 23, 50).
        let mut x = [0i8; 18];
        for i in 0..9 {
            x[2 * i] = i as i8 + 1;
            x[2 * i + 1] = (10 * (i + 1)).min(127) as i8;
        }
        let mut w = [0i8; 18];
        w[..9].fill(1);
        w[9 + 4] = 2;
        let half = [QuantizedMultiplier::from_real(0.5).unwrap(); 2];
        let params = Conv2dParams {
            groups: 2,
            ..Conv2dParams::square(3)
        };
        let mut out = [0i8; 2];
        conv2d_reference(
            &params,
            Nhwc::new(1, 3, 3, 2),
            &x,
            &w,
            None,
            &rq(&half, 0, Clamp::NONE),
            Nhwc::new(1, 1, 1, 2),
            &mut out,
        )
        .unwrap();
        // 45 * 0.5 = 22.5 rounds up (ties toward +inf in the high mul) to 23; 100 * 0.5 = 50.
        assert_eq!(out, [23, 50]);
    }

    #[test]
    fn asymmetric_padding_and_stride() {
        // 1 channel 3x3 input of ones, 2x2 kernel of ones, padding top 1 bottom 0 left 0
        // right 2, stride 1: padded 4x5, output 3x4. Each output counts the real pixels in its
        // 2x2 window.
        let x = [1i8; 9];
        let w = [1i8; 4];
        let params = Conv2dParams {
            padding: Padding {
                top: 1,
                bottom: 0,
                left: 0,
                right: 2,
            },
            ..Conv2dParams::square(2)
        };
        let shape = params.output_shape(Nhwc::new(1, 3, 3, 1), 1).unwrap();
        assert_eq!(shape, Nhwc::new(1, 3, 4, 1));
        let m = unit(1);
        let mut out = [0i8; 12];
        conv2d_reference(
            &params,
            Nhwc::new(1, 3, 3, 1),
            &x,
            &w,
            None,
            &rq(&m[..1], 0, Clamp::NONE),
            shape,
            &mut out,
        )
        .unwrap();
        // Row 0 sees padded row 0 (padding) and input row 0; rows 1, 2 see two input rows.
        // Columns: x = 0, 1 cover two real columns, x = 2 one, x = 3 none.
        assert_eq!(out, [2, 2, 1, 0, 4, 4, 2, 0, 4, 4, 2, 0]);

        // Stride 2 on the same: padded 4x5, output 2x2, windows at (0,0),(0,2),(2,0),(2,2).
        let params2 = Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            ..params
        };
        let shape2 = params2.output_shape(Nhwc::new(1, 3, 3, 1), 1).unwrap();
        assert_eq!(shape2, Nhwc::new(1, 2, 2, 1));
        let mut out2 = [0i8; 4];
        conv2d_reference(
            &params2,
            Nhwc::new(1, 3, 3, 1),
            &x,
            &w,
            None,
            &rq(&m[..1], 0, Clamp::NONE),
            shape2,
            &mut out2,
        )
        .unwrap();
        assert_eq!(out2, [2, 1, 4, 2]);
    }

    #[test]
    fn dilation_two() {
        // 5x5 input x = y * 5 + x, 3x3 kernel dilation 2 (span 5): one output, the sum of the
        // nine pixels at even coordinates with weight 1 each, minus the centre (weight 0).
        let x: [i8; 25] = core::array::from_fn(|i| i as i8);
        let mut w = [1i8; 9];
        w[4] = 0;
        let params = Conv2dParams {
            dilation_h: 2,
            dilation_w: 2,
            ..Conv2dParams::square(3)
        };
        let m = [QuantizedMultiplier::from_real(0.25).unwrap()];
        let mut out = [0i8; 1];
        conv2d_reference(
            &params,
            Nhwc::new(1, 5, 5, 1),
            &x,
            &w,
            None,
            &rq(&m, 0, Clamp::NONE),
            Nhwc::new(1, 1, 1, 1),
            &mut out,
        )
        .unwrap();
        // Even coordinates: 0 2 4 10 12 14 20 22 24 sum 108, minus centre 12 = 96; / 4 = 24.
        assert_eq!(out, [24]);
    }

    #[test]
    fn groups_two_and_clamp() {
        // 4 input channels, 2 groups of 2, 1x1 kernel, 4 output channels (2 per group).
        // Group 0 sees channels 0, 1; group 1 channels 2, 3.
        let x = [10i8, 20, 30, 40];
        // Output channel weights (over the group's two inputs):
        let w = [1i8, 1, 1, -1, 2, 0, -1, -1];
        let m = unit(4);
        let mut out = [0i8; 4];
        let params = Conv2dParams {
            groups: 2,
            ..Conv2dParams::square(1)
        };
        conv2d_reference(
            &params,
            Nhwc::new(1, 1, 1, 4),
            &x,
            &w,
            Some(&[0, 0, 0, 100]),
            &rq(&m[..4], 0, Clamp { min: 0, max: 50 }),
            Nhwc::new(1, 1, 1, 4),
            &mut out,
        )
        .unwrap();
        // oc0 = 10 + 20 = 30, oc1 = 10 - 20 = -10 -> clamp 0, oc2 = 2 * 30 = 60 -> 50,
        // oc3 = -30 - 40 + 100 = 30.
        assert_eq!(out, [30, 0, 50, 30]);
    }

    #[test]
    fn bad_parameters_are_errors() {
        let x = [0i8; 16];
        let w = [0i8; 9];
        let m = unit(1);
        let r = rq(&m[..1], 0, Clamp::NONE);
        let ok = Conv2dParams::square(3);
        let run = |p: Conv2dParams, w: &[i8], out_shape: Nhwc| {
            let mut out = [0i8; 4];
            let len = out_shape.len().unwrap_or(0).min(4);
            conv2d_reference(
                &p,
                Nhwc::new(1, 4, 4, 1),
                &x,
                w,
                None,
                &r,
                out_shape,
                &mut out[..len],
            )
        };
        let s = Nhwc::new(1, 2, 2, 1);
        assert!(run(ok, &w, s).is_ok());
        let bad = [
            Conv2dParams { stride_h: 0, ..ok },
            Conv2dParams {
                dilation_w: 0,
                ..ok
            },
            Conv2dParams { groups: 0, ..ok },
            Conv2dParams { kernel_h: 0, ..ok },
            Conv2dParams { groups: 2, ..ok },
            Conv2dParams { kernel_h: 5, ..ok },
            Conv2dParams {
                dilation_h: 2,
                ..ok
            },
            Conv2dParams {
                input_zero_point: 128,
                ..ok
            },
        ];
        for p in bad {
            assert!(run(p, &w, s).is_err(), "{p:?}");
        }
        assert!(run(ok, &w[..8], s).is_err());
        assert!(run(ok, &w, Nhwc::new(1, 2, 1, 1)).is_err());
        assert!(run(ok, &w, Nhwc::new(1, 2, 2, 0)).is_err());
        let mut w128 = w;
        w128[3] = -128;
        assert!(run(ok, &w128, s).is_err());
        let huge = Conv2dParams {
            padding: Padding {
                top: usize::MAX,
                ..Padding::NONE
            },
            ..ok
        };
        assert_eq!(
            run(huge, &w, s),
            Err(Error::SizeOverflow("conv padded input"))
        );
    }
}
