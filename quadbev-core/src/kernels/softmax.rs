//! Fixed-point softmax along an axis of an int8 tensor (reference version): the depth
//! distribution over the depth bins (in NHWC the channel axis, contiguous; any
//! `(outer, axis, inner)` layout is accepted).
//!
//! The algorithm is TFLite's int8 reference softmax with gemmlowp's fixed-point exp and
//! reciprocal (independently checkable against TFLite); the code is our own. The output
//! quantization is fixed as in TFLite: scale `1/256`, zero point `-128`.
//!
//! # Steps and the precision each keeps
//!
//! 1. Input difference: `d = x - max(row)`, an exact integer in `[-255, 0]`.
//! 2. Scaling by `beta * s_in`: `d` is multiplied by a Q31 multiplier with a left shift
//!    ([`SoftmaxParams::from_scale`]: `beta * s_in * 2^26` as `m * 2^shift`, TFLite's
//!    `PreprocessSoftmaxScaling` with 5 integer bits) giving `z` in Q5.26 (5 integer bits,
//!    26 fraction bits: resolution `1.5e-8`, range `[-32, 0]`), rounded to nearest by the
//!    doubling high multiply. Differences below `diff_min` (where `z` would leave that range,
//!    TFLite's `CalculateInputRadius`) are treated as `exp = 0` and output `-128`.
//! 3. `exp(z)` in Q0.31 (gemmlowp's `exp_on_negative_values`): `z` is split into a remainder
//!    in `[-1/4, 0)`, evaluated by a 4th-order Taylor polynomial around `-1/8` in Q0.31, times
//!    the precomputed Q0.31 constants `exp(-2^k)` for `k = -2..4` selected by the bits of the
//!    rest, each product rounded (`SaturatingRoundingDoublingHighMul`). `exp(0)` is
//!    `2^31 - 1`. Measured absolute error below `1.8e-7` over `[-32, 0]`.
//! 4. Sum: each exp rounded (to nearest, ties away) to Q12.19 and summed exactly in `i32`; the
//!    axis is at most 4,095 long so the sum (`<= 4095 * 2^19`) cannot overflow. Resolution of
//!    each term `2^-19`.
//! 5. Reciprocal: the sum is normalised to `2^k * (1 + f)` with `f` in Q0.31 (count leading
//!    zeros) and `1 / (1 + f)` evaluated by gemmlowp's Newton-Raphson (3 iterations in Q2.29,
//!    start `48/17 - 32/17 * (1 + f) / 2`), result in Q0.31.
//! 6. Output: `exp * (1 / (1 + f))` (doubling high multiply, Q0.31) divided by
//!    `2^(k + 31 - 8)` (rounding to nearest, ties away; a divisor `>= 2^32` gives 0), plus
//!    the zero point `-128`, clamped to `[-128, 127]`.
//!
//! Measured loss against a float softmax on the dequantized input, quantized to the same
//! output grid (test `loss_against_float_softmax`, 400 random rows of 1-160 bins, input scales
//! 0.02-0.5): 0 of 32,371 outputs differ. The test asserts at most 1 LSB (1/256) everywhere and
//! fewer than 5 % of outputs off by one, since a float value within ~1e-7 of a rounding tie
//! may round either way.

use super::axis::AxisLayout;
use crate::error::{check_len, Error, Result};
use crate::fixed_point::{
    rounding_divide_by_pot, saturating_rounding_doubling_high_mul as srdhm, QuantizedMultiplier,
};

/// Integer bits of the scaled input difference (TFLite's `kScaledDiffIntegerBits`).
pub const SCALED_DIFF_INTEGER_BITS: i32 = 5;
/// Integer bits of the sum of exponentials (TFLite's `kAccumulationIntegerBits`).
pub const ACCUMULATION_INTEGER_BITS: i32 = 12;
/// Longest supported axis: the Q12.19 sum of exps must fit `i32`.
pub const MAX_AXIS: usize = 4095;
/// Output zero point (the output scale is `1/256`).
pub const OUTPUT_ZERO_POINT: i32 = -128;

/// The quantized parameters of a softmax.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SoftmaxParams {
    /// Q31 significand of `beta * s_in * 2^26 / 2^left_shift`, in `[2^30, 2^31)`.
    pub input_beta_multiplier: i32,
    /// Left shift applied to the difference before the multiply, in `[0, 30]`.
    pub input_beta_left_shift: i32,
    /// Smallest difference `x - max` that takes part (`<= 0`).
    pub diff_min: i32,
}

impl SoftmaxParams {
    /// TFLite's `PreprocessSoftmaxScaling` and `CalculateInputRadius` for an input scale and
    /// `beta` (1 for a plain softmax). Errors unless `beta * s_in` is in `[2^-26, 16)`.
    pub fn from_scale(input_scale: f64, beta: f64) -> Result<Self> {
        let bs = beta * input_scale;
        if !(bs.is_finite() && bs > 0.0) {
            return Err(Error::InvalidParameter(
                "softmax beta * scale must be finite and > 0",
            ));
        }
        let mut real = bs * (1u64 << (31 - SCALED_DIFF_INTEGER_BITS)) as f64;
        let cap = ((1u64 << 31) - 1) as f64;
        if real > cap {
            real = cap;
        }
        let q = QuantizedMultiplier::from_real(real)?;
        if q.shift < 0 || q.multiplier == 0 {
            return Err(Error::MultiplierOutOfRange);
        }
        // floor((2^5 - 1) * 2^26 / 2^shift), exact in f64.
        let radius =
            ((1i64 << SCALED_DIFF_INTEGER_BITS) - 1) * (1i64 << (31 - SCALED_DIFF_INTEGER_BITS));
        let radius = radius >> q.shift;
        let p = Self {
            input_beta_multiplier: q.multiplier,
            input_beta_left_shift: q.shift,
            diff_min: -(radius as i32),
        };
        p.check()?;
        Ok(p)
    }

    /// Checks the stored fields.
    pub fn check(&self) -> Result<()> {
        QuantizedMultiplier::from_parts(self.input_beta_multiplier, self.input_beta_left_shift)?;
        if self.input_beta_left_shift < 0 || self.diff_min > 0 {
            return Err(Error::InvalidParameter("softmax shift < 0 or diff_min > 0"));
        }
        Ok(())
    }

    /// `exp(beta * s_in * d)` in Q0.31 for a difference `d <= 0`, or 0 when `d < diff_min`.
    #[inline]
    pub fn exp_of_diff(&self, d: i32) -> i32 {
        if d < self.diff_min {
            return 0;
        }
        let shifted = ((d as i64) << self.input_beta_left_shift)
            .clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        exp_on_negative_values_q5(srdhm(shifted, self.input_beta_multiplier))
    }
}

/// Saturating `x * 2^e` for `e` in `[0, 31)` (gemmlowp's `SaturatingRoundingMultiplyByPOT`
/// with a positive exponent).
#[inline]
fn saturating_shl(x: i32, e: u32) -> i32 {
    let threshold = (1i32 << (31 - e)) - 1;
    if x > threshold {
        i32::MAX
    } else if x < -threshold {
        i32::MIN
    } else {
        x << e
    }
}

/// `exp(a)` for `a` in Q0.31 in `[-1/4, 0)`, result Q0.31.
#[inline]
fn exp_on_interval_between_negative_one_quarter_and_0_excl(a: i32) -> i32 {
    const EXP_MINUS_ONE_EIGHTH: i32 = 1_895_147_668;
    const ONE_THIRD: i32 = 715_827_883;
    let x = a.wrapping_add(1 << 28); // a + 1/8, in [-1/8, 1/8)
    let x2 = srdhm(x, x);
    let x3 = srdhm(x2, x);
    let x4 = srdhm(x2, x2);
    let x4_over_4 = rounding_divide_by_pot(x4, 2);
    let poly = rounding_divide_by_pot(
        srdhm(x4_over_4.wrapping_add(x3), ONE_THIRD).wrapping_add(x2),
        1,
    );
    EXP_MINUS_ONE_EIGHTH.wrapping_add(srdhm(EXP_MINUS_ONE_EIGHTH, x.wrapping_add(poly)))
}

/// `exp(a)` for `a <= 0` in Q5.26, result Q0.31 (gemmlowp's `exp_on_negative_values` with 5
/// integer bits).
#[inline]
pub fn exp_on_negative_values_q5(a: i32) -> i32 {
    const FRACTION_BITS: i32 = 31 - SCALED_DIFF_INTEGER_BITS;
    const ONE_QUARTER: i32 = 1 << (FRACTION_BITS - 2);
    // exp(-2^k) in Q0.31 for k = -2..=4.
    const EXP_NEG_POT: [(i32, i32); 7] = [
        (-2, 1_672_461_947),
        (-1, 1_302_514_674),
        (0, 790_015_084),
        (1, 290_630_308),
        (2, 39_332_535),
        (3, 720_401),
        (4, 242),
    ];
    let a_mod_quarter_minus_one_quarter = (a & (ONE_QUARTER - 1)) - ONE_QUARTER;
    let mut result = exp_on_interval_between_negative_one_quarter_and_0_excl(saturating_shl(
        a_mod_quarter_minus_one_quarter,
        SCALED_DIFF_INTEGER_BITS as u32,
    ));
    let remainder = a_mod_quarter_minus_one_quarter.wrapping_sub(a);
    for (k, m) in EXP_NEG_POT {
        if remainder & (1 << (FRACTION_BITS + k)) != 0 {
            result = srdhm(result, m);
        }
    }
    if a == 0 {
        i32::MAX
    } else {
        result
    }
}

/// `1 / (1 + a)` for `a` in Q0.31 in `[0, 1)`, result Q0.31 (gemmlowp's
/// `one_over_one_plus_x_for_x_in_0_1`).
#[inline]
fn one_over_one_plus_x_for_x_in_0_1(a: i32) -> i32 {
    const C48_OVER_17: i32 = 1_515_870_810; // Q2.29
    const CNEG32_OVER_17: i32 = -1_010_580_540; // Q2.29
    const ONE_Q2: i32 = 1 << 29;
    // Rounding half sum of a and 1 (Q0.31 one = 2^31 - 1), ties away from zero.
    let sum = a as i64 + i32::MAX as i64;
    let half_denominator = ((sum + if sum >= 0 { 1 } else { -1 }) / 2) as i32;
    let mut x = C48_OVER_17.wrapping_add(srdhm(half_denominator, CNEG32_OVER_17));
    for _ in 0..3 {
        let half_denominator_times_x = srdhm(half_denominator, x);
        let one_minus = ONE_Q2.wrapping_sub(half_denominator_times_x);
        x = x.wrapping_add(saturating_shl(srdhm(x, one_minus), 2));
    }
    saturating_shl(x, 1)
}

/// The reciprocal of a positive Q12.19 sum: `(scale, k)` with `1 / sum ~= scale * 2^-31 *
/// 2^-k`, scale in Q0.31 (TFLite's `GetReciprocal`).
#[inline]
pub(crate) fn reciprocal_of_sum(sum: i32) -> (i32, i32) {
    let headroom_plus_one = (sum as u32).leading_zeros();
    let num_bits_over_unit = ACCUMULATION_INTEGER_BITS - headroom_plus_one as i32;
    let shifted_sum_minus_one = ((sum as u32) << headroom_plus_one).wrapping_sub(1 << 31) as i32;
    (
        one_over_one_plus_x_for_x_in_0_1(shifted_sum_minus_one),
        num_bits_over_unit,
    )
}

/// The output of one element from its exp (Q0.31) and the row's reciprocal.
#[inline]
pub(crate) fn output_of_exp(exp: i32, scale: i32, num_bits_over_unit: i32) -> i8 {
    let e = num_bits_over_unit + 31 - 8;
    let p = srdhm(scale, exp);
    // |p| < 2^31: a divisor of 2^32 or more rounds it to 0.
    let unsat = if e >= 32 {
        0
    } else {
        rounding_divide_by_pot(p, e)
    };
    (unsat + OUTPUT_ZERO_POINT).clamp(-128, 127) as i8
}

/// Checks the layout and buffers of a softmax.
pub(crate) fn check_softmax(
    input: &[i8],
    layout: AxisLayout,
    params: &SoftmaxParams,
    output: &[i8],
) -> Result<()> {
    layout.check_nonzero("softmax layout")?;
    if layout.axis > MAX_AXIS {
        return Err(Error::InvalidParameter("softmax axis longer than 4095"));
    }
    params.check()?;
    let len = layout.len()?;
    check_len("softmax input", len, input.len())?;
    check_len("softmax output", len, output.len())
}

/// Softmax along the axis of `layout`, reference version. Output scale 1/256, zero point -128.
pub fn softmax(
    input: &[i8],
    layout: AxisLayout,
    params: &SoftmaxParams,
    output: &mut [i8],
) -> Result<()> {
    check_softmax(input, layout, params, output)?;
    let (axis, inner) = (layout.axis, layout.inner);
    for o in 0..layout.outer {
        for i in 0..inner {
            let at = |a: usize| (o * axis + a) * inner + i;
            let max = (0..axis).map(|a| input[at(a)] as i32).max().unwrap_or(0);
            let mut sum = 0i32;
            for a in 0..axis {
                let exp = params.exp_of_diff(input[at(a)] as i32 - max);
                sum += rounding_divide_by_pot(exp, ACCUMULATION_INTEGER_BITS);
            }
            let (scale, k) = reciprocal_of_sum(sum);
            for a in 0..axis {
                let d = input[at(a)] as i32 - max;
                output[at(a)] = if d < params.diff_min {
                    OUTPUT_ZERO_POINT as i8
                } else {
                    output_of_exp(params.exp_of_diff(d), scale, k)
                };
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q5(v: f64) -> i32 {
        (v * (1u64 << 26) as f64).round() as i32
    }

    #[test]
    fn exp_matches_float() {
        // exp(0) is the Q0.31 one; elsewhere the measured error is below 1.8e-7 (~380 * 2^-31:
        // the Taylor remainder and up to eight rounded products).
        assert_eq!(exp_on_negative_values_q5(0), i32::MAX);
        let mut worst = 0f64;
        let mut z = -31.9f64;
        while z < 0.0 {
            let got = exp_on_negative_values_q5(q5(z)) as f64 / 2f64.powi(31);
            let want = (q5(z) as f64 / (1u64 << 26) as f64).exp();
            worst = worst.max((got - want).abs());
            z += 0.0137;
        }
        assert!(worst < 2.5e-7, "worst exp error {worst}");
    }

    #[test]
    fn reciprocal_matches_float() {
        for sum_f in [1.0f64, 1.5, 2.0, 3.7, 100.25, 4094.9] {
            let sum = (sum_f * (1u64 << 19) as f64) as i32;
            let (scale, k) = reciprocal_of_sum(sum);
            let got = scale as f64 / 2f64.powi(31) / 2f64.powi(k);
            let want = (1u64 << 19) as f64 / sum as f64;
            assert!((got / want - 1.0).abs() < 1e-8, "{sum_f}: {got} vs {want}");
        }
    }

    #[test]
    fn params_hand_worked() {
        // s_in = 1/16, beta = 1: real = 2^-4 * 2^26 = 2^22 = 0.5 * 2^23: m = 2^30, shift 23.
        // Radius: floor(31 * 2^26 / 2^23) = 248.
        let p = SoftmaxParams::from_scale(1.0 / 16.0, 1.0).unwrap();
        assert_eq!(
            p,
            SoftmaxParams {
                input_beta_multiplier: 1 << 30,
                input_beta_left_shift: 23,
                diff_min: -248
            }
        );
        assert!(SoftmaxParams::from_scale(0.0, 1.0).is_err());
        assert!(SoftmaxParams::from_scale(16.0, 1.0).is_err());
    }

    #[test]
    fn uniform_and_one_hot_rows() {
        let p = SoftmaxParams::from_scale(0.1, 1.0).unwrap();
        // Four equal logits: 1/4 each -> 64 - 128 = -64.
        let mut y = [0i8; 4];
        softmax(&[5, 5, 5, 5], AxisLayout::new(1, 4, 1), &p, &mut y).unwrap();
        assert_eq!(y, [-64; 4]);
        // One element far above the rest (difference 255 at scale 0.1 -> e^-25.5 ~ 8e-12):
        // 1.0 clamps to 127 and the others are 0 -> -128.
        softmax(
            &[-128, 127, -128, -128],
            AxisLayout::new(1, 4, 1),
            &p,
            &mut y,
        )
        .unwrap();
        assert_eq!(y, [-128, 127, -128, -128]);
        // Two logits differing by ln 3 (s_in = ln 3 / 10, difference 10): 3/4 and 1/4 ->
        // 192 - 128 = 64 and 64 - 128 = -64.
        let p = SoftmaxParams::from_scale(3f64.ln() / 10.0, 1.0).unwrap();
        let mut y2 = [0i8; 2];
        softmax(&[10, 0], AxisLayout::new(1, 2, 1), &p, &mut y2).unwrap();
        assert_eq!(y2, [64, -64]);
    }

    #[test]
    fn strided_layout_matches_contiguous() {
        // The same rows laid out (outer 2, axis 3, inner 2) and contiguously.
        let p = SoftmaxParams::from_scale(0.05, 1.0).unwrap();
        let strided = [10i8, -20, 40, 0, -90, 20, 1, 2, 3, 4, 5, 6];
        let mut y = [0i8; 12];
        softmax(&strided, AxisLayout::new(2, 3, 2), &p, &mut y).unwrap();
        for o in 0..2 {
            for i in 0..2 {
                let row: Vec<i8> = (0..3).map(|a| strided[(o * 3 + a) * 2 + i]).collect();
                let mut r = [0i8; 3];
                softmax(&row, AxisLayout::new(1, 3, 1), &p, &mut r).unwrap();
                let got: Vec<i8> = (0..3).map(|a| y[(o * 3 + a) * 2 + i]).collect();
                assert_eq!(got, r);
            }
        }
    }

    /// Deterministic xorshift for test data.
    fn rng(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    #[test]
    fn loss_against_float_softmax() {
        let mut s = 0x1234_5678_9abc_def0u64;
        let mut worst = 0i32;
        let mut total = 0u64;
        let mut off = 0u64;
        for case in 0..400 {
            let axis = 1 + (rng(&mut s) % 160) as usize;
            let scale = [0.02, 0.05, 0.1, 0.2, 0.5][case % 5];
            let p = SoftmaxParams::from_scale(scale, 1.0).unwrap();
            let x: Vec<i8> = (0..axis).map(|_| rng(&mut s) as u8 as i8).collect();
            let mut y = vec![0i8; axis];
            softmax(&x, AxisLayout::new(1, axis, 1), &p, &mut y).unwrap();
            let m = *x.iter().max().unwrap() as f64;
            let e: Vec<f64> = x.iter().map(|&v| ((v as f64 - m) * scale).exp()).collect();
            let sum: f64 = e.iter().sum();
            for (yi, ei) in y.iter().zip(&e) {
                let want = ((ei / sum * 256.0).round() - 128.0).clamp(-128.0, 127.0) as i32;
                let err = (*yi as i32 - want).abs();
                worst = worst.max(err);
                total += 1;
                off += u64::from(err > 0);
            }
        }
        eprintln!("softmax vs float: max {worst} LSB, {off} of {total} elements off by one");
        // Measured: 0 of 32,371 differ; a value within ~1e-7 of a rounding tie may flip, so
        // the bound is 1 LSB and a small fraction.
        assert!(worst <= 1, "worst {worst} LSB");
        assert!(off * 20 < total, "{off} of {total} elements off by one");
    }

    #[test]
    fn bad_parameters() {
        let p = SoftmaxParams::from_scale(0.1, 1.0).unwrap();
        let x = [0i8; 8];
        let mut y = [0i8; 8];
        assert!(matches!(
            softmax(&x, AxisLayout::new(2, 0, 4), &p, &mut y),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            softmax(&x, AxisLayout::new(2, 4, 1), &p, &mut y[..7]),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            softmax(&x, AxisLayout::new(usize::MAX, 2, 1), &p, &mut y),
            Err(Error::SizeOverflow(_))
        ));
        assert!(softmax(&x, AxisLayout::new(1, 4096, 1), &p, &mut y).is_err());
        let mut bad = p;
        bad.input_beta_multiplier = 5;
        assert!(softmax(&x, AxisLayout::new(2, 4, 1), &bad, &mut y).is_err());
    }
}
