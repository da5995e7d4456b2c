//! Elementwise add of two int8 tensors with per-input requantization (reference version).
//!
//! The arithmetic is TFLite's int8 reference `Add` (`AddElementwise`), step by step:
//!
//! 1. `v_i = (x_i - zp_i) << left_shift` with `left_shift = 20`: a 9-bit difference moved up so
//!    that the following roundings lose nothing that matters (`255 << 20 < 2^28`).
//! 2. `r_i = MultiplyByQuantizedMultiplierSmallerThanOneExp(v_i, M_i)` with
//!    `M_i = s_i / (2 max(s_1, s_2))` (in `(0, 1/2]`): `SaturatingRoundingDoublingHighMul` then
//!    `RoundingDivideByPOT` ([`Rounding::Double`]).
//! 3. `y = zp_out + MultiplyByQuantizedMultiplierSmallerThanOneExp(r_1 + r_2, M_out)` with
//!    `M_out = 2 max(s_1, s_2) / (2^20 s_out)`, then the fused clamp.
//!
//! [`AddParams::from_scales`] builds the parameters from the scales with plain `f64` arithmetic
//! (works without `std`). A model may select [`Rounding::Single`] (TFLite's single-rounding
//! build), which replaces every multiply in steps 2 and 3; the default is double rounding.
//!
//! No overflow is possible with checked parameters: `|v_i| <= 255 * 2^20`, `|r_1 + r_2| <
//! 2^29`, and the final add saturates.

use super::Clamp;
use crate::error::{check_len, Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};

/// TFLite's `left_shift` for int8 add.
pub const ADD_LEFT_SHIFT: i32 = 20;

/// Quantized parameters of an add, built on the host from the three quantizations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AddParams {
    /// Zero point of input 1, in `[-128, 127]`.
    pub input1_zero_point: i32,
    /// Zero point of input 2, in `[-128, 127]`.
    pub input2_zero_point: i32,
    /// Zero point of the output, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// Headroom shift of the differences, in `[0, 20]` (TFLite: 20).
    pub left_shift: i32,
    /// `s_1 / (2 max(s_1, s_2))`, a multiplier `< 1` (shift `<= 0`).
    pub input1_multiplier: QuantizedMultiplier,
    /// `s_2 / (2 max(s_1, s_2))`, a multiplier `< 1` (shift `<= 0`).
    pub input2_multiplier: QuantizedMultiplier,
    /// `2 max(s_1, s_2) / (2^left_shift s_out)`, a multiplier `< 1` (shift `<= 0`).
    pub output_multiplier: QuantizedMultiplier,
    /// Fused activation in the output domain.
    pub clamp: Clamp,
    /// Rounding of the three multiplies.
    pub rounding: Rounding,
}

impl AddParams {
    /// Builds TFLite's int8 add parameters from scales and zero points (double rounding).
    /// Errors on non-positive or non-finite scales, zero points outside `[-128, 127]`, a bad
    /// clamp, or an output multiplier `>= 1` (an output scale `2^20` times finer than the
    /// inputs').
    pub fn from_scales(
        input1: (f64, i32),
        input2: (f64, i32),
        output: (f64, i32),
        clamp: Clamp,
    ) -> Result<Self> {
        for s in [input1.0, input2.0, output.0] {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::InvalidParameter("add scale must be finite and > 0"));
            }
        }
        let twice_max = 2.0
            * if input1.0 > input2.0 {
                input1.0
            } else {
                input2.0
            };
        let real_out = twice_max / ((1u64 << ADD_LEFT_SHIFT) as f64 * output.0);
        let p = Self {
            input1_zero_point: input1.1,
            input2_zero_point: input2.1,
            output_zero_point: output.1,
            left_shift: ADD_LEFT_SHIFT,
            input1_multiplier: QuantizedMultiplier::from_real(input1.0 / twice_max)?,
            input2_multiplier: QuantizedMultiplier::from_real(input2.0 / twice_max)?,
            output_multiplier: QuantizedMultiplier::from_real(real_out)?,
            clamp,
            rounding: Rounding::Double,
        };
        p.check()?;
        Ok(p)
    }

    /// Checks every field's range (what a model loader calls on stored parameters).
    pub fn check(&self) -> Result<()> {
        for zp in [
            self.input1_zero_point,
            self.input2_zero_point,
            self.output_zero_point,
        ] {
            if !(-128..=127).contains(&zp) {
                return Err(Error::InvalidParameter(
                    "add zero point outside [-128, 127]",
                ));
            }
        }
        if !(0..=ADD_LEFT_SHIFT).contains(&self.left_shift) {
            return Err(Error::InvalidParameter("add left shift outside [0, 20]"));
        }
        for m in [
            self.input1_multiplier,
            self.input2_multiplier,
            self.output_multiplier,
        ] {
            // Re-validate the significand and shift, and demand a multiplier < 1.
            QuantizedMultiplier::from_parts(m.multiplier, m.shift)?;
            if m.shift > 0 {
                return Err(Error::MultiplierOutOfRange);
            }
        }
        self.clamp.check()
    }

    /// Input `x` of input 1 after steps 1 and 2.
    #[inline]
    pub(crate) fn scale1(&self, x: i8) -> i32 {
        let v = (x as i32 - self.input1_zero_point) << self.left_shift;
        self.input1_multiplier.apply(v, self.rounding)
    }

    /// Input `x` of input 2 after steps 1 and 2.
    #[inline]
    pub(crate) fn scale2(&self, x: i8) -> i32 {
        let v = (x as i32 - self.input2_zero_point) << self.left_shift;
        self.input2_multiplier.apply(v, self.rounding)
    }

    /// Step 3 on the sum of the scaled inputs.
    #[inline]
    pub(crate) fn finish(&self, raw_sum: i32) -> i8 {
        let y = self
            .output_multiplier
            .apply(raw_sum, self.rounding)
            .saturating_add(self.output_zero_point);
        y.clamp(self.clamp.min as i32, self.clamp.max as i32) as i8
    }

    /// The same add with its inputs exchanged: `swapped().add_one(b, a) == add_one(a, b)`
    /// for every pair (the scaled inputs are summed in `i32`, exactly, in either order), so
    /// an in-place add over input 2 runs as one over input 1.
    pub const fn swapped(&self) -> Self {
        Self {
            input1_zero_point: self.input2_zero_point,
            input2_zero_point: self.input1_zero_point,
            input1_multiplier: self.input2_multiplier,
            input2_multiplier: self.input1_multiplier,
            ..*self
        }
    }

    /// One element, the whole reference arithmetic.
    #[inline]
    pub fn add_one(&self, a: i8, b: i8) -> i8 {
        self.finish(self.scale1(a) + self.scale2(b))
    }
}

/// `output[i] = a[i] + b[i]` in the quantized domain, reference version. All three slices have
/// the same length.
pub fn add(a: &[i8], b: &[i8], params: &AddParams, output: &mut [i8]) -> Result<()> {
    params.check()?;
    check_len("add input 2", a.len(), b.len())?;
    check_len("add output", a.len(), output.len())?;
    for ((o, &x), &y) in output.iter_mut().zip(a).zip(b) {
        *o = params.add_one(x, y);
    }
    Ok(())
}

/// In-place add, reference version: `a[i] = a[i] + b[i]` (the output overwrites input 1).
pub fn add_in_place(a: &mut [i8], b: &[i8], params: &AddParams) -> Result<()> {
    params.check()?;
    check_len("add input 2", a.len(), b.len())?;
    for (x, &y) in a.iter_mut().zip(b) {
        *x = params.add_one(*x, y);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exchanged add gives every pair's bytes, exhaustively, for scales in both orders,
    /// both roundings and a clamp.
    #[test]
    fn swapped_gives_the_same_sum_for_every_pair() {
        let clamp = Clamp { min: -100, max: 90 };
        for (s1, s2, z1, z2) in [
            (0.02, 0.5, -7, 33),
            (0.5, 0.02, 100, -128),
            (0.1, 0.1, 0, 1),
        ] {
            for rounding in [Rounding::Double, Rounding::Single] {
                let mut p = AddParams::from_scales((s1, z1), (s2, z2), (0.3, -5), clamp).unwrap();
                p.rounding = rounding;
                let q = p.swapped();
                assert_eq!(q.swapped(), p);
                for a in i8::MIN..=i8::MAX {
                    for b in i8::MIN..=i8::MAX {
                        assert_eq!(q.add_one(b, a), p.add_one(a, b), "{a} {b} {p:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn equal_scales_hand_worked() {
        // s1 = s2 = 0.5, s_out = 1: twice_max = 1, M_1 = M_2 = 1/2 (m = 2^30, shift 0),
        // M_out = 1 / 2^20 (m = 2^30, shift -19).
        let p = AddParams::from_scales((0.5, 0), (0.5, 0), (1.0, 0), Clamp::NONE).unwrap();
        assert_eq!(
            p.input1_multiplier,
            QuantizedMultiplier {
                multiplier: 1 << 30,
                shift: 0
            }
        );
        assert_eq!(
            p.output_multiplier,
            QuantizedMultiplier {
                multiplier: 1 << 30,
                shift: -19
            }
        );
        // 3 * 0.5 + 4 * 0.5 = 3.5 -> 4 at scale 1 (v = 3 << 20, r = 3 << 19 exactly, sum
        // 7 << 19; M_out: SRDHM halves to 7 << 18, divide by 2^19 -> 3.5 -> 4, away from 0).
        assert_eq!(p.add_one(3, 4), 4);
        assert_eq!(p.add_one(-3, -4), -4);
        assert_eq!(p.add_one(2, 4), 3);
        assert_eq!(p.add_one(127, 127), 127);
        assert_eq!(p.add_one(-128, -128), -128);
    }

    #[test]
    fn different_scales_and_zero_points() {
        // x1 = (20 - 10) * 0.1 = 1.0, x2 = (-5 - (-25)) * 0.05 = 1.0; sum 2.0 at 0.02, zp 3 ->
        // 100 + 3 = 103.
        let p = AddParams::from_scales((0.1, 10), (0.05, -25), (0.02, 3), Clamp::NONE).unwrap();
        assert_eq!(p.add_one(20, -5), 103);
        // Saturation: 127 at 0.1 (11.7) + 127 at 0.05 (7.6) = 19.3 / 0.02 -> clamps to 127.
        assert_eq!(p.add_one(127, 127), 127);
        // ReLU clamp [zp, 127]: -1.0 + 0.0 -> -50 + 3 = -47 -> clamped to 3.
        let relu = Clamp { min: 3, max: 127 };
        let q = AddParams::from_scales((0.1, 10), (0.05, -25), (0.02, 3), relu).unwrap();
        assert_eq!(p.add_one(0, -25), -47);
        assert_eq!(q.add_one(0, -25), 3);
    }

    #[test]
    fn in_place_matches_out_of_place() {
        let p = AddParams::from_scales((0.07, -3), (0.11, 5), (0.13, -1), Clamp::NONE).unwrap();
        let a: Vec<i8> = (-128..=127).collect();
        let b: Vec<i8> = a.iter().rev().copied().collect();
        let mut out = vec![0i8; 256];
        add(&a, &b, &p, &mut out).unwrap();
        let mut c = a.clone();
        add_in_place(&mut c, &b, &p).unwrap();
        assert_eq!(c, out);
    }

    #[test]
    fn bad_parameters() {
        let p = AddParams::from_scales((0.1, 0), (0.1, 0), (0.1, 0), Clamp::NONE).unwrap();
        let mut o = [0i8; 3];
        assert!(matches!(
            add(&[1, 2, 3], &[1, 2], &p, &mut o),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            add(&[1, 2, 3], &[1, 2, 3], &p, &mut o[..2]),
            Err(Error::BufferLength { .. })
        ));
        assert!(AddParams::from_scales((0.0, 0), (0.1, 0), (0.1, 0), Clamp::NONE).is_err());
        assert!(AddParams::from_scales((f64::NAN, 0), (0.1, 0), (0.1, 0), Clamp::NONE).is_err());
        assert!(AddParams::from_scales((0.1, 200), (0.1, 0), (0.1, 0), Clamp::NONE).is_err());
        // Output scale 2^21 times finer: M_out >= 1.
        assert!(AddParams::from_scales(
            (1.0, 0),
            (1.0, 0),
            (1.0 / (1u64 << 21) as f64, 0),
            Clamp::NONE
        )
        .is_err());
        let mut bad = p;
        bad.left_shift = 21;
        assert!(add(&[0], &[0], &bad, &mut o[..1]).is_err());
        let mut bad = p;
        bad.input1_multiplier.shift = 1;
        assert!(add(&[0], &[0], &bad, &mut o[..1]).is_err());
        let mut bad = p;
        bad.clamp = Clamp { min: 5, max: 4 };
        assert!(add(&[0], &[0], &bad, &mut o[..1]).is_err());
    }
}
