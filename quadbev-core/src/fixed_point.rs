//! Fixed-point requantization: the arithmetic contract every INT8 kernel shares.
//!
//! # Contract
//!
//! A real multiplier `M > 0` is stored as a Q31 significand `m` in `[2^30, 2^31)` and a shift
//! `s` in `[-31, 30]` with `M ~= m * 2^(s - 31)`, exactly as TFLite's `QuantizeMultiplier`
//! (significand rounded half away from zero; a significand that rounds up to `2^31` is halved
//! and the shift raised). `M == 0` gives `m = 0, s = 0`. Multipliers below `2^-32` flush to
//! zero as TFLite does (every product would round to zero anyway); negative, non-finite and
//! `M >= 2^30` multipliers are [`Error::MultiplierOutOfRange`].
//!
//! Applying the multiplier to an `i32` accumulator `x` comes in two named modes, chosen once per
//! model ([`Rounding`]) and never mixed:
//!
//! * [`Rounding::Double`] (default, gemmlowp / TFLite reference):
//!   `RoundingDivideByPOT(SaturatingRoundingDoublingHighMul(x << max(s, 0), m), max(-s, 0))`.
//!   The doubling high multiply rounds to nearest with ties toward +infinity (its nudge is
//!   `2^30` for non-negative products and `1 - 2^30` for negative ones, then a division that
//!   truncates toward zero) and saturates only `i32::MIN * i32::MIN`; the power-of-two divide
//!   rounds to nearest with ties away from zero. The left shift saturates instead of wrapping
//!   (TFLite leaves that overflow undefined; it cannot occur with a valid model).
//! * [`Rounding::Single`] (TFLite's `TFLITE_SINGLE_ROUNDING`):
//!   `(x * m + 2^(30 - s)) >> (31 - s)` in 64 bits: one rounding, to nearest, ties toward
//!   +infinity, saturated to `i32`.
//!
//! No function here panics or overflows for any input.

use crate::error::{Error, Result};

/// How a [`QuantizedMultiplier`] rounds; stored once per model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Rounding {
    /// gemmlowp's double rounding, as TFLite's reference kernels (the default).
    #[default]
    Double,
    /// TFLite's single-rounding variant.
    Single,
}

/// A real multiplier as a Q31 significand and a power-of-two shift (positive = left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct QuantizedMultiplier {
    /// Q31 significand in `[2^30, 2^31)`, or 0.
    pub multiplier: i32,
    /// Shift in `[-31, 30]`; the real value is `multiplier * 2^(shift - 31)`.
    pub shift: i32,
}

/// Smallest accepted shift.
pub const MIN_SHIFT: i32 = -31;
/// Largest accepted shift.
pub const MAX_SHIFT: i32 = 30;

impl QuantizedMultiplier {
    /// The multiplier 0: every accumulator maps to 0.
    pub const ZERO: Self = Self {
        multiplier: 0,
        shift: 0,
    };

    /// Builds a multiplier from its parts, checking the contract (significand 0 or in
    /// `[2^30, 2^31)`, shift in `[-31, 30]`). Used when reading a blob.
    pub fn from_parts(multiplier: i32, shift: i32) -> Result<Self> {
        let significand_ok = multiplier == 0 || multiplier >= (1 << 30);
        if !significand_ok || !(MIN_SHIFT..=MAX_SHIFT).contains(&shift) {
            return Err(Error::MultiplierOutOfRange);
        }
        Ok(Self { multiplier, shift })
    }

    /// Quantizes a real multiplier as TFLite's `QuantizeMultiplier` does (see the module
    /// contract). Works without `std`: `frexp` is done on the bits.
    pub fn from_real(real: f64) -> Result<Self> {
        if !real.is_finite() || real < 0.0 {
            return Err(Error::MultiplierOutOfRange);
        }
        if real == 0.0 {
            return Ok(Self::ZERO);
        }
        let bits = real.to_bits();
        let biased_exp = ((bits >> 52) & 0x7ff) as i32;
        if biased_exp == 0 {
            // Subnormal: far below 2^-32, flushes to zero like TFLite.
            return Ok(Self::ZERO);
        }
        // real = q * 2^exp with q in [0.5, 1).
        let mut exp = biased_exp - 1022;
        let q = f64::from_bits((bits & !(0x7ffu64 << 52)) | (1022u64 << 52));
        // q * 2^31 is in [2^30, 2^31) with at most 22 fraction bits: adding 0.5 is exact,
        // and truncation of a positive value then rounds half away from zero.
        let mut q_fixed = (q * 2147483648.0 + 0.5) as i64;
        if q_fixed == 1i64 << 31 {
            q_fixed /= 2;
            exp += 1;
        }
        if exp < MIN_SHIFT {
            return Ok(Self::ZERO);
        }
        if exp > MAX_SHIFT {
            return Err(Error::MultiplierOutOfRange);
        }
        Ok(Self {
            multiplier: q_fixed as i32,
            shift: exp,
        })
    }

    /// The real value this multiplier stands for.
    pub fn to_real(self) -> f64 {
        let mut v = self.multiplier as f64;
        let mut e = self.shift - 31;
        while e > 0 {
            v *= 2.0;
            e -= 1;
        }
        while e < 0 {
            v *= 0.5;
            e += 1;
        }
        v
    }

    /// Applies the multiplier to `x` with the given rounding (see the module contract).
    #[inline]
    pub fn apply(self, x: i32, rounding: Rounding) -> i32 {
        match rounding {
            Rounding::Double => multiply_by_quantized_multiplier(x, self.multiplier, self.shift),
            Rounding::Single => {
                multiply_by_quantized_multiplier_single(x, self.multiplier, self.shift)
            }
        }
    }
}

/// gemmlowp `SaturatingRoundingDoublingHighMul`: `round(a * b / 2^31)`, to nearest with ties
/// toward +infinity, saturating the one overflowing case `i32::MIN * i32::MIN` to `i32::MAX`.
#[inline]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    // |ab + nudge| / 2^31 <= 2^31 - 1 for every pair but the excluded one.
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// gemmlowp `RoundingDivideByPOT`: `x / 2^exponent` rounded to nearest, ties away from zero.
/// `exponent` is clamped to `[0, 31]` (31 already maps every `i32` to -1, 0 or 1).
#[inline]
pub fn rounding_divide_by_pot(x: i32, exponent: i32) -> i32 {
    let exponent = exponent.clamp(0, 31);
    let mask = ((1i64 << exponent) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> exponent) + i32::from(remainder > threshold)
}

/// TFLite `MultiplyByQuantizedMultiplier` with double rounding. A left shift that would
/// overflow saturates (undefined behaviour in TFLite; impossible with a valid model).
#[inline]
pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    let shift = shift.clamp(MIN_SHIFT, MAX_SHIFT);
    let left = shift.max(0);
    let right = (-shift).max(0);
    let shifted = (x as i64) << left;
    let shifted = shifted.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    rounding_divide_by_pot(
        saturating_rounding_doubling_high_mul(shifted, multiplier),
        right,
    )
}

/// TFLite `MultiplyByQuantizedMultiplier` under `TFLITE_SINGLE_ROUNDING`: one rounding, to
/// nearest with ties toward +infinity, result saturated to `i32`.
#[inline]
pub fn multiply_by_quantized_multiplier_single(x: i32, multiplier: i32, shift: i32) -> i32 {
    let shift = shift.clamp(MIN_SHIFT, MAX_SHIFT);
    let total_shift = 31 - shift; // in [1, 62]
    let round = 1i64 << (total_shift - 1);
    // |x * m| < 2^62 and round <= 2^61: no i64 overflow.
    let result = (x as i64 * multiplier as i64 + round) >> total_shift;
    result.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// Requantizes an `i32` accumulator to `i8`: multiply, add the output zero point (saturating),
/// clamp to `[act_min, act_max]`.
#[inline]
pub fn requantize(
    acc: i32,
    qm: QuantizedMultiplier,
    rounding: Rounding,
    output_zero_point: i32,
    act_min: i8,
    act_max: i8,
) -> i8 {
    let v = qm.apply(acc, rounding).saturating_add(output_zero_point);
    v.clamp(act_min as i32, act_max as i32) as i8
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q30: i32 = 1 << 30; // 0.5 in Q31

    #[test]
    fn srdhm_table() {
        // (a, b, expected, why)
        let cases: &[(i32, i32, i32, &str)] = &[
            (i32::MIN, i32::MIN, i32::MAX, "the one saturating case"),
            (
                i32::MIN,
                i32::MAX,
                -(i32::MAX),
                "-2^31*(2^31-1)/2^31 = -(2^31-1)",
            ),
            (
                i32::MAX,
                i32::MAX,
                i32::MAX - 1,
                "(2^31-1)^2/2^31 = 2^31-2+2^-31",
            ),
            (3, Q30, 2, "1.5 ties up to 2"),
            (-3, Q30, -1, "-1.5 ties toward +inf to -1"),
            (5, Q30, 3, "2.5 -> 3"),
            (-5, Q30, -2, "-2.5 -> -2"),
            (1, Q30, 1, "0.5 -> 1"),
            (-1, Q30, 0, "-0.5 -> 0"),
            (7, 0, 0, "multiplier 0"),
            (100, i32::MAX, 100, "100*(1-2^-31) rounds to 100"),
            (-100, i32::MAX, -100, ""),
            (1 << 20, 1 << 29, 1 << 18, "exact quarter"),
        ];
        for &(a, b, want, why) in cases {
            assert_eq!(
                saturating_rounding_doubling_high_mul(a, b),
                want,
                "{a} {b}: {why}"
            );
        }
    }

    #[test]
    fn rdbpot_table() {
        let cases: &[(i32, i32, i32)] = &[
            (5, 1, 3),   // 2.5 -> 3
            (-5, 1, -3), // -2.5 -> -3 (away from zero)
            (3, 1, 2),
            (-3, 1, -2),
            (1, 1, 1),   // 0.5 -> 1
            (-1, 1, -1), // -0.5 -> -1
            (6, 2, 2),   // 1.5 -> 2
            (-6, 2, -2),
            (5, 2, 1), // 1.25 -> 1
            (-5, 2, -1),
            (7, 0, 7),
            (i32::MAX, 31, 1),  // 0.99999 -> 1
            (i32::MIN, 31, -1), // exactly -1
            (1 << 30, 31, 1),   // 0.5 -> 1
            (-(1 << 30), 31, -1),
            ((1 << 30) - 1, 31, 0),
            (i32::MIN, 0, i32::MIN),
            (i32::MAX, 1, 1 << 30), // (2^31-1)/2 = 2^30 - 0.5 -> 2^30
        ];
        for &(x, e, want) in cases {
            assert_eq!(rounding_divide_by_pot(x, e), want, "{x} >> {e}");
        }
    }

    #[test]
    fn rdbpot_matches_exact_rounding() {
        // Exact rational rounding, half away from zero, computed with i64 and f64-free logic.
        for x in -1000i32..=1000 {
            for e in 0..8 {
                let d = 1i64 << e;
                let xi = x as i64;
                let q = xi.abs() / d;
                let r = xi.abs() % d;
                let rounded = if 2 * r >= d { q + 1 } else { q };
                let want = if xi < 0 { -rounded } else { rounded };
                assert_eq!(rounding_divide_by_pot(x, e) as i64, want, "{x} {e}");
            }
        }
    }

    #[test]
    fn quantize_multiplier_table() {
        let cases: &[(f64, i32, i32)] = &[
            (0.0, 0, 0),
            (0.5, 1 << 30, 0),
            (0.25, 1 << 30, -1),
            (1.0, 1 << 30, 1),
            (0.75, 3 << 29, 0),
            // 1 - 2^-40 rounds the significand up to 2^31, which is halved: (2^30, 1).
            (1.0 - 1.0 / (1u64 << 40) as f64, 1 << 30, 1),
            // Smallest representable: 2^-32 = 0.5 * 2^-31.
            (1.0 / (1u64 << 32) as f64, 1 << 30, -31),
            // Below that flushes to zero.
            (1.0 / (1u64 << 33) as f64, 0, 0),
            // Largest: just below 2^30.
            ((1u64 << 30) as f64 * 0.75, 3 << 29, 30),
        ];
        for &(real, m, s) in cases {
            let q = QuantizedMultiplier::from_real(real).unwrap();
            assert_eq!((q.multiplier, q.shift), (m, s), "{real}");
        }
        for bad in [-0.5, f64::NAN, f64::INFINITY, (1u64 << 30) as f64, 1e300] {
            assert_eq!(
                QuantizedMultiplier::from_real(bad),
                Err(Error::MultiplierOutOfRange),
                "{bad}"
            );
        }
    }

    #[test]
    fn quantize_multiplier_round_trip_is_close() {
        let mut r = 1e-9f64;
        while r < 1e9 {
            let q = QuantizedMultiplier::from_real(r).unwrap();
            assert!(q.multiplier >= 1 << 30);
            let rel = (q.to_real() - r).abs() / r;
            assert!(rel <= 2.0f64.powi(-31), "{r}: rel {rel}");
            r *= 1.37;
        }
    }

    #[test]
    fn from_parts_checks_contract() {
        assert!(QuantizedMultiplier::from_parts(1 << 30, -31).is_ok());
        assert!(QuantizedMultiplier::from_parts(i32::MAX, 30).is_ok());
        assert!(QuantizedMultiplier::from_parts(0, 0).is_ok());
        assert!(QuantizedMultiplier::from_parts(1 << 30, 31).is_err());
        assert!(QuantizedMultiplier::from_parts(1 << 30, -32).is_err());
        assert!(QuantizedMultiplier::from_parts(12345, 0).is_err());
        assert!(QuantizedMultiplier::from_parts(-(1 << 30), 0).is_err());
    }

    /// Exact `round(x * m * 2^(s-31))` with the given tie rule, by 128-bit integer arithmetic.
    fn exact(x: i32, m: i32, s: i32, ties_up: bool) -> i64 {
        let num = x as i128 * m as i128;
        let sh = 31 - s; // >= 1
        let d = 1i128 << sh;
        let fl = num.div_euclid(d);
        let rem = num.rem_euclid(d);
        let r = if 2 * rem > d || (2 * rem == d && (ties_up || num > 0)) {
            fl + 1
        } else {
            fl
        };
        r.clamp(i32::MIN as i128, i32::MAX as i128) as i64
    }

    #[test]
    fn largest_conv3x3x512_accumulators() {
        // 3*3*512 products of (x - zp) in [-255, 255] and w in [-127, 127], plus a bias of the
        // same magnitude: the largest accumulator a 3x3x512 convolution can produce.
        let max_acc = 3 * 3 * 512 * 255 * 127; // 149_230_080
        assert_eq!(max_acc, 149_230_080);
        let worst = 2 * max_acc;
        for &acc in &[max_acc, -max_acc, worst, -worst] {
            for &real in &[1e-6, 3.3e-4, 0.0123, 0.4999] {
                let q = QuantizedMultiplier::from_real(real).unwrap();
                let d = multiply_by_quantized_multiplier(acc, q.multiplier, q.shift) as i64;
                let s = multiply_by_quantized_multiplier_single(acc, q.multiplier, q.shift) as i64;
                let e = exact(acc, q.multiplier, q.shift, true);
                // Single rounding is exact; double rounding is within one of it.
                assert_eq!(s, e, "single {acc} {real}");
                assert!((d - e).abs() <= 1, "double {acc} {real}: {d} vs {e}");
                // And both agree with the real product to within the multiplier's precision.
                let f = acc as f64 * real;
                assert!((d as f64 - f).abs() <= 1.0, "{acc} {real}: {d} vs {f}");
            }
        }
    }

    #[test]
    fn shifts_at_both_ends() {
        // shift 30: x * 2^30 * (m / 2^31); x = 1, m = 2^30 -> 2^29; the left shift saturates
        // for x = 4 (4 << 30 overflows), giving i32::MAX * 0.5 rounded.
        assert_eq!(multiply_by_quantized_multiplier(1, 1 << 30, 30), 1 << 29);
        assert_eq!(multiply_by_quantized_multiplier(4, 1 << 30, 30), 1 << 30);
        assert_eq!(
            multiply_by_quantized_multiplier(-4, 1 << 30, 30),
            -(1 << 30)
        );
        assert_eq!(
            multiply_by_quantized_multiplier_single(1, 1 << 30, 30),
            1 << 29
        );
        assert_eq!(
            multiply_by_quantized_multiplier_single(8, 1 << 30, 30),
            i32::MAX
        ); // 2^32 saturates
           // shift -31, m = 2^30: the real multiplier is 2^-32.
           // i32::MAX * 2^-32 = 0.4999999998: double rounding first rounds the high mul to
           // 2^30 (= 0.5 after the divide), then rounds that tie away from zero to 1. Single
           // rounding gives the true nearest, 0. This is the documented double-rounding artifact.
           // i32::MIN * 2^-32 = -0.5 exactly: the divide ties away from zero (-1); single
           // rounding ties toward +inf (0).
        assert_eq!(multiply_by_quantized_multiplier(i32::MAX, 1 << 30, -31), 1);
        assert_eq!(multiply_by_quantized_multiplier(i32::MIN, 1 << 30, -31), -1);
        assert_eq!(
            multiply_by_quantized_multiplier_single(i32::MIN, 1 << 30, -31),
            0
        );
        assert_eq!(
            multiply_by_quantized_multiplier_single(i32::MAX, 1 << 30, -31),
            0
        );
    }

    #[test]
    fn ties_at_half() {
        let half = QuantizedMultiplier::from_real(0.5).unwrap();
        // +0.5 and -0.5 after scaling: x = 1 and x = -1 times 0.5.
        assert_eq!(half.apply(1, Rounding::Double), 1);
        assert_eq!(half.apply(-1, Rounding::Double), 0); // SRDHM ties toward +inf
        assert_eq!(half.apply(1, Rounding::Single), 1);
        assert_eq!(half.apply(-1, Rounding::Single), 0);
        // With a right shift the tie lands in RoundingDivideByPOT: 0.25 * 2 = 0.5, 0.25 * -2.
        let quarter = QuantizedMultiplier::from_real(0.25).unwrap();
        assert_eq!(quarter.apply(2, Rounding::Double), 1);
        assert_eq!(quarter.apply(-2, Rounding::Double), -1); // away from zero
        assert_eq!(quarter.apply(-2, Rounding::Single), 0); // ties up
        assert_eq!(quarter.apply(6, Rounding::Double), 2); // 1.5
        assert_eq!(quarter.apply(-6, Rounding::Double), -2);
        assert_eq!(quarter.apply(-6, Rounding::Single), -1);
    }

    #[test]
    fn multiplier_zero() {
        for x in [i32::MIN, -1, 0, 1, i32::MAX] {
            assert_eq!(QuantizedMultiplier::ZERO.apply(x, Rounding::Double), 0);
            assert_eq!(QuantizedMultiplier::ZERO.apply(x, Rounding::Single), 0);
        }
    }

    #[test]
    fn requantize_clamps_and_offsets() {
        let q = QuantizedMultiplier::from_real(0.5).unwrap();
        assert_eq!(requantize(10, q, Rounding::Double, 3, -128, 127), 8);
        assert_eq!(requantize(1000, q, Rounding::Double, 0, -128, 127), 127);
        assert_eq!(requantize(-1000, q, Rounding::Double, 0, -128, 127), -128);
        // ReLU with zero point -5: minimum is the zero point.
        assert_eq!(requantize(-40, q, Rounding::Double, -5, -5, 127), -5);
        assert_eq!(
            requantize(i32::MAX, q, Rounding::Double, i32::MAX, -128, 127),
            127
        );
    }
}
