//! Concatenation of int8 tensors along one axis, with per-input requantization (reference).
//!
//! Every input is seen as `(outer, axis_i, inner)` ([`AxisLayout`]) with the same `outer` and
//! `inner`; the output is `(outer, sum axis_i, inner)`. In NHWC, concatenation along channels is
//! `outer = n * h * w, inner = 1` ([`concat_channels`]); temporal fusion concatenates the current
//! BEV features with the warped previous ones this way.
//!
//! # Requantization
//!
//! Each input carries a [`ConcatRequant`], built on the host by
//! [`ConcatRequant::from_scales`]:
//!
//! * when the input's scale and zero point equal the output's, the input is copied unchanged
//!   (`identity`), which is exact;
//! * otherwise `y = clamp(zp_out + M_i (x - zp_i), -128, 127)` with `M_i = s_i / s_out` as a
//!   [`QuantizedMultiplier`] applied with the model's [`Rounding`] (default: gemmlowp double
//!   rounding, to nearest). The result is the correctly rounded `x` on the output grid up to the
//!   double rounding's rare ties, i.e. within 1 LSB of the float value, and bit-exact integer
//!   arithmetic on every target.
//!
//! # Against TFLite's int8 semantics
//!
//! TFLite's int8 `CONCATENATION` requires every input to share the output's scale and zero
//! point (its `Prepare` rejects anything else; the converter inserts a separate requantize op),
//! so on such models this kernel is the identity copy and agrees bit for bit. TFLite's uint8
//! path (`ConcatenationWithScaling`) requantizes differing inputs in `float`:
//! `round(x * s_i / s_out - zp_i * s_i / s_out) + zp_out`. That float rounding can differ from
//! the integer multiplier here by one LSB near ties; we chose the integer form so that the result
//! does not depend on the target's float unit and matches the rest of the requantization
//! contract (DESIGN.md section 3).

use super::axis::AxisLayout;
use crate::error::{check_len, Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};

/// How one input maps onto the output's quantization.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConcatRequant {
    /// The input's quantization equals the output's: copy bytes.
    pub identity: bool,
    /// Input zero point, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// `s_in / s_out` (unused when `identity`).
    pub multiplier: QuantizedMultiplier,
}

impl ConcatRequant {
    /// The identity: input and output share a quantization.
    pub const IDENTITY: Self = Self {
        identity: true,
        input_zero_point: 0,
        multiplier: QuantizedMultiplier::ZERO,
    };

    /// Builds the requantization of an input `(s_in, zp_in)` to the output `(s_out, zp_out)`.
    pub fn from_scales(input: (f64, i32), output: (f64, i32)) -> Result<Self> {
        for s in [input.0, output.0] {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::InvalidParameter(
                    "concat scale must be finite and > 0",
                ));
            }
        }
        for zp in [input.1, output.1] {
            if !(-128..=127).contains(&zp) {
                return Err(Error::InvalidParameter(
                    "concat zero point outside [-128, 127]",
                ));
            }
        }
        if input == output {
            return Ok(Self::IDENTITY);
        }
        Ok(Self {
            identity: false,
            input_zero_point: input.1,
            multiplier: QuantizedMultiplier::from_real(input.0 / output.0)?,
        })
    }

    pub(crate) fn check(&self) -> Result<()> {
        if !(-128..=127).contains(&self.input_zero_point) {
            return Err(Error::InvalidParameter(
                "concat zero point outside [-128, 127]",
            ));
        }
        QuantizedMultiplier::from_parts(self.multiplier.multiplier, self.multiplier.shift)?;
        Ok(())
    }

    /// One element.
    #[inline]
    pub fn apply(&self, x: i8, output_zero_point: i32, rounding: Rounding) -> i8 {
        if self.identity {
            return x;
        }
        let y = self
            .multiplier
            .apply(x as i32 - self.input_zero_point, rounding)
            .saturating_add(output_zero_point);
        y.clamp(-128, 127) as i8
    }
}

/// One input of a concatenation: its data (`outer * axis_len * inner` elements), its extent
/// along the axis, and its requantization.
#[derive(Debug, Clone, Copy)]
pub struct ConcatInput<'a> {
    /// The input tensor.
    pub data: &'a [i8],
    /// Its extent along the concatenation axis.
    pub axis_len: usize,
    /// How it maps onto the output quantization.
    pub requant: ConcatRequant,
}

/// Concatenates `inputs` along the axis of `(outer, _, inner)`; the output has
/// `outer * sum(axis_len) * inner` elements. `output_zero_point` and `rounding` apply to the
/// requantized inputs.
pub fn concat(
    inputs: &[ConcatInput<'_>],
    outer: usize,
    inner: usize,
    output_zero_point: i32,
    rounding: Rounding,
    output: &mut [i8],
) -> Result<()> {
    let total_axis = check(inputs, outer, inner, output_zero_point, output.len())?;
    // Every block below is in bounds: the lengths were checked above.
    let out_row = total_axis * inner;
    let mut offset = 0usize;
    for inp in inputs {
        let block = inp.axis_len * inner;
        for o in 0..outer {
            let src = &inp.data[o * block..(o + 1) * block];
            let dst = &mut output[o * out_row + offset..o * out_row + offset + block];
            if inp.requant.identity {
                dst.copy_from_slice(src);
            } else {
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d = inp.requant.apply(s, output_zero_point, rounding);
                }
            }
        }
        offset += block;
    }
    Ok(())
}

/// The checks of [`concat`] (shared with the optimized kernel): returns the output's extent
/// along the axis, `sum axis_i`.
pub(crate) fn check(
    inputs: &[ConcatInput<'_>],
    outer: usize,
    inner: usize,
    output_zero_point: i32,
    output_len: usize,
) -> Result<usize> {
    if inputs.is_empty() {
        return Err(Error::InvalidParameter("concat of no inputs"));
    }
    if outer == 0 || inner == 0 {
        return Err(Error::ZeroDimension("concat outer/inner"));
    }
    if !(-128..=127).contains(&output_zero_point) {
        return Err(Error::InvalidParameter(
            "concat zero point outside [-128, 127]",
        ));
    }
    let mut total_axis = 0usize;
    for inp in inputs {
        if inp.axis_len == 0 {
            return Err(Error::ZeroDimension("concat input axis"));
        }
        inp.requant.check()?;
        let len = AxisLayout::new(outer, inp.axis_len, inner).len()?;
        check_len("concat input", len, inp.data.len())?;
        total_axis = total_axis
            .checked_add(inp.axis_len)
            .ok_or(Error::SizeOverflow("concat axis"))?;
    }
    let out_len = AxisLayout::new(outer, total_axis, inner).len()?;
    check_len("concat output", out_len, output_len)?;
    Ok(total_axis)
}

/// Concatenation along the channels of NHWC tensors with `pixels = n * h * w` pixels each
/// (each input's `axis_len` is its channel count).
pub fn concat_channels(
    inputs: &[ConcatInput<'_>],
    pixels: usize,
    output_zero_point: i32,
    rounding: Rounding,
    output: &mut [i8],
) -> Result<()> {
    concat(inputs, pixels, 1, output_zero_point, rounding, output)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_identity_and_requantized() {
        // Two pixels; input a has 2 channels at the output's quantization (0.1, 0), input b 1
        // channel at (0.2, 4): y = 0 + 2 (x - 4).
        let a = [1i8, 2, 3, 4];
        let b = [10i8, -60];
        let rb = ConcatRequant::from_scales((0.2, 4), (0.1, 0)).unwrap();
        assert!(!rb.identity);
        let inputs = [
            ConcatInput {
                data: &a,
                axis_len: 2,
                requant: ConcatRequant::from_scales((0.1, 0), (0.1, 0)).unwrap(),
            },
            ConcatInput {
                data: &b,
                axis_len: 1,
                requant: rb,
            },
        ];
        let mut out = [0i8; 6];
        concat_channels(&inputs, 2, 0, Rounding::Double, &mut out).unwrap();
        // (10 - 4) * 2 = 12; (-60 - 4) * 2 = -128.
        assert_eq!(out, [1, 2, 12, 3, 4, -128]);
    }

    #[test]
    fn requantization_is_double_rounded_and_within_one_lsb() {
        // s_in / s_out = 1/3: m = round(2/3 * 2^31) = 1431655765, shift -1; zp_out = 5.
        let r = ConcatRequant::from_scales((0.1, 0), (0.3, 5)).unwrap();
        assert_eq!(
            r.multiplier,
            QuantizedMultiplier {
                multiplier: 1_431_655_765,
                shift: -1
            }
        );
        // Hand-worked double rounding: x = 3: SRDHM(3, m) = round(2.0) = 2, /2 -> 1 -> 6.
        // x = 1: SRDHM = round(0.667) = 1, then 1/2 = 0.5 rounds away -> 1 -> 6 (exact 5.33
        // would give 5: the double rounding's one-LSB case). x = -3: -2 -> -1 -> 4.
        // x = 127: SRDHM = round(84.67) = 85, /2 = 42.5 -> 43 -> 48.
        for (x, want) in [(3i8, 6i8), (1, 6), (0, 5), (-3, 4), (127, 48)] {
            assert_eq!(r.apply(x, 5, Rounding::Double), want, "x = {x}");
        }
        // Every input within 1 LSB of the correctly rounded value.
        for x in -128i8..=127 {
            let exact = (5.0 + x as f64 / 3.0).round();
            let got = r.apply(x, 5, Rounding::Double) as f64;
            assert!((got - exact).abs() <= 1.0, "x = {x}");
        }
        // Single rounding is the correctly rounded value here (no ties at 1/3).
        for x in -128i8..=127 {
            let exact = (5.0 + x as f64 / 3.0).round() as i8;
            assert_eq!(r.apply(x, 5, Rounding::Single), exact, "x = {x}");
        }
    }

    #[test]
    fn general_axis() {
        // dims [2, A, 2] with A = 1 and 2, concatenated along axis 1 (outer 2, inner 2).
        let a = [1i8, 2, 3, 4]; // [[1 2]] [[3 4]]
        let b = [5i8, 6, 7, 8, 9, 10, 11, 12];
        let inputs = [
            ConcatInput {
                data: &a,
                axis_len: 1,
                requant: ConcatRequant::IDENTITY,
            },
            ConcatInput {
                data: &b,
                axis_len: 2,
                requant: ConcatRequant::IDENTITY,
            },
        ];
        let mut out = [0i8; 12];
        concat(&inputs, 2, 2, 0, Rounding::Double, &mut out).unwrap();
        assert_eq!(out, [1, 2, 5, 6, 7, 8, 3, 4, 9, 10, 11, 12]);
    }

    #[test]
    fn bad_parameters() {
        let a = [0i8; 4];
        let id = ConcatRequant::IDENTITY;
        let mut out = [0i8; 8];
        let one = [ConcatInput {
            data: &a,
            axis_len: 2,
            requant: id,
        }];
        assert!(matches!(
            concat(&[], 1, 1, 0, Rounding::Double, &mut out),
            Err(Error::InvalidParameter(_))
        ));
        assert!(matches!(
            concat(&one, 2, 1, 0, Rounding::Double, &mut out),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            concat(&one, 3, 1, 0, Rounding::Double, &mut out[..6]),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            concat(&one, 0, 1, 0, Rounding::Double, &mut out),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            concat(&one, usize::MAX, 2, 0, Rounding::Double, &mut out),
            Err(Error::SizeOverflow(_))
        ));
        let zero = [ConcatInput {
            data: &a,
            axis_len: 0,
            requant: id,
        }];
        assert!(matches!(
            concat(&zero, 2, 1, 0, Rounding::Double, &mut out),
            Err(Error::ZeroDimension(_))
        ));
        assert!(ConcatRequant::from_scales((0.0, 0), (1.0, 0)).is_err());
        assert!(ConcatRequant::from_scales((1.0, 300), (1.0, 0)).is_err());
    }
}
