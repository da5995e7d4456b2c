//! Fully connected / pointwise layer (the occupancy MLP): `out[r][o] = requant(sum_i
//! (x[r][i] - zp) * w[o][i] + bias[o])`, i.e. `[rows][in] x [out][in]^T`, with per-output-channel
//! requantization and a fused clamp. Weights are row-major `[out][in]` (a 1x1 OHWI filter),
//! int8 in `[-127, 127]`; `in <= MAX_KERNEL_DEPTH`; bias magnitude at most `MAX_ABS_BIAS`.
//!
//! A fully connected layer over `rows` vectors is the 1x1 convolution over an NHWC tensor
//! `rows x 1 x 1 x in` ([`FcShape::as_conv`]): the optimized path is the convolution's
//! ([`super::conv_dispatch::conv2d`] on the kernel table's path), so both share one bit-exact
//! suite.

use super::conv::{check_bias, check_weights, Conv2dParams, MAX_KERNEL_DEPTH};
use super::transpose_conv::dot_offset;
use super::{Nhwc, Requant};
use crate::error::{check_len, checked_product, Error, Result};
use crate::fixed_point::requantize;

/// Sizes of a fully connected layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FcShape {
    /// Independent input vectors (e.g. BEV cells).
    pub rows: usize,
    /// Input features.
    pub in_features: usize,
    /// Output features.
    pub out_features: usize,
}

impl FcShape {
    /// Errors on a zero size, an overflowing size or a too deep dot product.
    pub fn check(&self) -> Result<()> {
        if self.rows == 0 || self.in_features == 0 || self.out_features == 0 {
            return Err(Error::ZeroDimension("fully connected size"));
        }
        if self.in_features > MAX_KERNEL_DEPTH {
            return Err(Error::InvalidParameter(
                "fully connected input features exceed MAX_KERNEL_DEPTH",
            ));
        }
        checked_product(&[self.rows, self.in_features], "fully connected input")?;
        checked_product(&[self.rows, self.out_features], "fully connected output")?;
        checked_product(
            &[self.out_features, self.in_features],
            "fully connected weights",
        )?;
        Ok(())
    }

    /// The same layer as a 1x1 convolution: parameters, input shape and output shape.
    pub fn as_conv(&self, input_zero_point: i32) -> (Conv2dParams, Nhwc, Nhwc) {
        (
            Conv2dParams {
                input_zero_point,
                ..Conv2dParams::square(1)
            },
            Nhwc::new(self.rows, 1, 1, self.in_features),
            Nhwc::new(self.rows, 1, 1, self.out_features),
        )
    }
}

/// The plain reference fully connected layer (see the module doc).
pub fn fully_connected_reference(
    shape: &FcShape,
    input: &[i8],
    input_zero_point: i32,
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output: &mut [i8],
) -> Result<()> {
    shape.check()?;
    if !(-128..=127).contains(&input_zero_point) {
        return Err(Error::InvalidParameter(
            "fully connected input zero point outside [-128, 127]",
        ));
    }
    let (rows, n_in, n_out) = (shape.rows, shape.in_features, shape.out_features);
    check_len("fully connected input", rows * n_in, input.len())?;
    check_len("fully connected output", rows * n_out, output.len())?;
    check_weights(weights, n_out * n_in)?;
    check_bias(bias, n_out)?;
    requant.check(n_out)?;
    for r in 0..rows {
        let x = &input[r * n_in..][..n_in];
        for o in 0..n_out {
            let w = &weights[o * n_in..][..n_in];
            let mut acc = dot_offset(x, w, input_zero_point);
            if let Some(b) = bias {
                acc += b[o];
            }
            output[r * n_out + o] = requantize(
                acc,
                requant.multipliers[o],
                requant.rounding,
                requant.output_zero_point,
                requant.clamp.min,
                requant.clamp.max,
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::conv::conv2d_reference;
    use crate::kernels::Clamp;

    #[test]
    fn two_rows_three_outputs_by_hand() {
        // x rows (zp 1): [3, 5] and [1, -1] stand for [2, 4] and [0, -2].
        // w: [1, 1], [2, -1], [-3, 0]; bias [0, 1, -2]; multipliers 1, 1, 0.5; out zp 2.
        let x = [3i8, 5, 1, -1];
        let w = [1i8, 1, 2, -1, -3, 0];
        let one = QuantizedMultiplier::from_real(1.0).unwrap();
        let half = QuantizedMultiplier::from_real(0.5).unwrap();
        let m = [one, one, half];
        let r = Requant {
            multipliers: &m,
            output_zero_point: 2,
            clamp: Clamp::NONE,
            rounding: Rounding::Double,
        };
        let s = FcShape {
            rows: 2,
            in_features: 2,
            out_features: 3,
        };
        let mut out = [0i8; 6];
        fully_connected_reference(&s, &x, 1, &w, Some(&[0, 1, -2]), &r, &mut out).unwrap();
        // Row 0: 2 + 4 = 6 -> 8; 4 - 4 + 1 = 1 -> 3; (-6 - 2) * 0.5 = -4 -> -2.
        // Row 1: 0 - 2 = -2 -> 0; 0 + 2 + 1 = 3 -> 5; (0 - 2) * 0.5 = -1 -> 1.
        assert_eq!(out, [8, 3, -2, 0, 5, 1]);

        // The same layer as a 1x1 convolution gives the same bytes.
        let (p, is, os) = s.as_conv(1);
        let mut out2 = [0i8; 6];
        conv2d_reference(&p, is, &x, &w, Some(&[0, 1, -2]), &r, os, &mut out2).unwrap();
        assert_eq!(out, out2);
    }

    #[test]
    fn bad_parameters_are_errors() {
        let m = [QuantizedMultiplier::ZERO; 2];
        let r = Requant {
            multipliers: &m,
            output_zero_point: 0,
            clamp: Clamp::NONE,
            rounding: Rounding::Double,
        };
        let s = FcShape {
            rows: 1,
            in_features: 2,
            out_features: 2,
        };
        let x = [0i8; 2];
        let w = [0i8; 4];
        let mut o = [0i8; 2];
        assert!(fully_connected_reference(&s, &x, 0, &w, None, &r, &mut o).is_ok());
        let z = FcShape { rows: 0, ..s };
        assert!(fully_connected_reference(&z, &x, 0, &w, None, &r, &mut o).is_err());
        let huge = FcShape {
            rows: usize::MAX,
            ..s
        };
        assert_eq!(
            fully_connected_reference(&huge, &x, 0, &w, None, &r, &mut o),
            Err(Error::SizeOverflow("fully connected input"))
        );
        assert!(fully_connected_reference(&s, &x, 200, &w, None, &r, &mut o).is_err());
        assert!(fully_connected_reference(&s, &x[..1], 0, &w, None, &r, &mut o).is_err());
        assert!(fully_connected_reference(&s, &x, 0, &w[..3], None, &r, &mut o).is_err());
        assert!(fully_connected_reference(&s, &x, 0, &w, Some(&[1]), &r, &mut o).is_err());
        assert!(fully_connected_reference(&s, &x, 0, &w, None, &r, &mut o[..1]).is_err());
        let r1 = Requant {
            multipliers: &m[..1],
            ..r
        };
        assert!(fully_connected_reference(&s, &x, 0, &w, None, &r1, &mut o).is_err());
    }
}
