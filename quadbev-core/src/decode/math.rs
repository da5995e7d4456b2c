//! The `f32` functions the decoders need, without `std`, from `micromath` 2.1.
//!
//! `micromath` is used here and only here: [`exp`] (box sizes from log sizes, and the sigmoid of
//! heatmap scores), [`atan2`] (box yaw from sin and cos) and [`ln`] (a pre-filter bound). Square roots are avoided: every
//! distance test compares squared distances.
//!
//! Accuracy, measured against `std` by the test `micromath_accuracy_against_std` (the
//! assertions pin the measured maxima with a small margin; `cargo test -p quadbev-core
//! micromath_accuracy -- --nocapture` prints them):
//!
//! * [`exp`]: relative error at most 2.39e-3 on `[-3, 3]` (the log sizes a detector regresses:
//!   5 cm to 20 m) and on `[-8, 8]`. A decoded box size is off by at most 0.24 %: 4.8 cm on a
//!   20 m bus, 1.1 cm on a 4.6 m car, 4 mm on a 1.7 m pedestrian; far below the 0.5 m / 2 m
//!   centre-distance matching of the validation (sizes do not enter it at all).
//! * [`sigmoid`] built on it: absolute error at most 5.3e-4 on `[-20, 20]`. Scores within that
//!   distance of the 0.1 threshold may fall on the other side than with `std`; the ranking is
//!   unaffected because the decoders rank by logit, not by score.
//! * [`ln`]: absolute error at most 0.118 on `(0, 1)`: poor, so it is used only for the
//!   detection decoder's conservative logit pre-filter (which leaves a margin of 1.0), never
//!   for a decoded value.
//! * [`atan2`]: absolute error at most 2.83e-3 rad (0.162 degrees) over all directions and
//!   magnitudes 1e-3 to 100 of the (sin, cos) pair. For a 4.6 m car that moves a corner by
//!   ~7 mm; for orientation metrics (nuScenes AOE) it is negligible.

use micromath::F32;

/// `e^x` by `micromath` for finite `x`; `exp(NaN) = NaN`, `exp(x) = inf` from `x = ln(f32::MAX)`
/// (88.72) up, `exp(-inf) = 0` (guarded here because the approximation is only defined for
/// finite inputs, and from 88.72 to 89.4 it built the exponent 128: a debug assertion in
/// `micromath`, a wrong value without it; found by fuzzing the box decoder).
#[inline]
pub fn exp(x: f32) -> f32 {
    if x.is_nan() {
        f32::NAN
    } else if x * core::f32::consts::LOG2_E >= 128.0 {
        f32::INFINITY
    } else if x == f32::NEG_INFINITY {
        0.0
    } else {
        F32(x).exp().0
    }
}

/// Logistic sigmoid `1 / (1 + e^-x)` in the form that never overflows: `1 / (1 + e^-x)` for
/// `x >= 0`, `e^x / (1 + e^x)` otherwise. Result in `[0, 1]`; `NaN` stays `NaN`.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + exp(-x))
    } else {
        let e = exp(x);
        e / (1.0 + e)
    }
}

/// Natural logarithm by `micromath` for finite `x > 0`; `NaN` for anything else (only used for
/// the detection decoder's logit pre-filter, which treats `NaN` as "no pre-filter").
#[inline]
pub fn ln(x: f32) -> f32 {
    if x.is_finite() && x > 0.0 {
        F32(x).ln().0
    } else {
        f32::NAN
    }
}

/// Four-quadrant arctangent of `y / x` in `[-pi, pi]` by `micromath`; `atan2(0, 0) = 0`
/// (`micromath` would give `NaN` there), `NaN` in gives `NaN` out.
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    if y == 0.0 && x == 0.0 {
        0.0
    } else {
        F32(y).atan2(F32(x)).0
    }
}

/// Maps `NaN` to `-inf`, so that in an argmax (ties to the lowest index) a `NaN` never beats a
/// number and ties with `-inf`.
#[inline]
pub(crate) fn nan_lowest(v: f32) -> f32 {
    if v.is_nan() {
        f32::NEG_INFINITY
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Past `ln(f32::MAX)` the result is infinite, not a panic (micromath's exponent 128) or
    /// a wrong value; just below it, finite and near `f32::MAX`.
    #[test]
    fn exp_overflows_to_infinity_at_the_f32_limit() {
        for x in [88.723f32, 88.8, 89.0, 89.39, 100.0, f32::MAX, f32::INFINITY] {
            assert_eq!(exp(x), f32::INFINITY, "exp({x})");
        }
        let below = exp(88.72);
        assert!(below.is_finite() && below > 3.3e38, "exp(88.72) = {below}");
        assert_eq!(exp(-200.0), 0.0);
        assert_eq!(sigmoid(-100.0), 0.0);
        assert_eq!(sigmoid(100.0), 1.0);
    }

    /// Pinned bounds: the measured maxima rounded up (see the module documentation).
    const EXP_DIMS_REL: f64 = 2.5e-3;
    const EXP_REL: f64 = 2.5e-3;
    const SIGMOID_ABS: f64 = 5.5e-4;
    const ATAN2_ABS: f64 = 2.9e-3;
    const LN_ABS: f64 = 0.12;

    #[test]
    fn micromath_accuracy_against_std() {
        // exp: relative error over the log sizes a detector regresses ([-3, 3]: 5 cm to 20 m)
        // and over a wider [-8, 8].
        let exp_rel_over = |lo: f32, hi: f32| {
            let steps = ((hi - lo) * 1000.0) as usize;
            (0..=steps)
                .map(|i| {
                    let x = lo + i as f32 * 1e-3;
                    let want = (x as f64).exp();
                    ((exp(x) as f64 - want) / want).abs()
                })
                .fold(0.0f64, f64::max)
        };
        let exp_dims = exp_rel_over(-3.0, 3.0);
        let exp_rel = exp_rel_over(-8.0, 8.0);
        // sigmoid: absolute error over the logit range.
        let mut sig_abs = 0.0f64;
        for i in 0..=40_000 {
            let x = -20.0 + i as f32 * 1e-3;
            let want = 1.0 / (1.0 + (-(x as f64)).exp());
            sig_abs = sig_abs.max((sigmoid(x) as f64 - want).abs());
        }
        // ln: absolute error over the score thresholds the decoders take, (0, 1).
        let mut ln_abs = 0.0f64;
        for i in 1..10_000 {
            let x = i as f32 * 1e-4;
            ln_abs = ln_abs.max((ln(x) as f64 - (x as f64).ln()).abs());
        }
        // atan2: absolute angular error over all directions and several magnitudes (the rot
        // head's (sin, cos) pair is not normalised).
        let mut atan_abs = 0.0f64;
        for i in 0..36_000 {
            let a = -core::f64::consts::PI + i as f64 * (2.0 * core::f64::consts::PI / 36_000.0);
            for m in [1e-3f64, 0.1, 0.7, 1.0, 3.0, 100.0] {
                let (y, x) = ((m * a.sin()) as f32, (m * a.cos()) as f32);
                let want = (y as f64).atan2(x as f64);
                let mut d = (atan2(y, x) as f64 - want).abs();
                // -pi and pi are the same direction.
                if d > core::f64::consts::PI {
                    d = 2.0 * core::f64::consts::PI - d;
                }
                atan_abs = atan_abs.max(d);
            }
        }
        println!(
            "micromath vs std: exp max rel err {exp_dims:.3e} on [-3, 3], {exp_rel:.3e} on \
             [-8, 8]; sigmoid max abs err {sig_abs:.3e}; ln max abs err {ln_abs:.3e} on \
             (0, 1); atan2 max abs err {atan_abs:.3e} rad \
             ({:.3} deg)",
            atan_abs.to_degrees()
        );
        assert!(
            exp_dims < EXP_DIMS_REL,
            "exp rel err on [-3, 3]: {exp_dims}"
        );
        assert!(exp_rel < EXP_REL, "exp rel err on [-8, 8]: {exp_rel}");
        assert!(sig_abs < SIGMOID_ABS, "sigmoid abs err {sig_abs}");
        assert!(atan_abs < ATAN2_ABS, "atan2 abs err {atan_abs}");
        assert!(ln_abs < LN_ABS, "ln abs err {ln_abs}");
    }

    #[test]
    fn special_values() {
        assert!(exp(f32::NAN).is_nan());
        assert_eq!(exp(f32::INFINITY), f32::INFINITY);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(200.0), f32::INFINITY);
        assert_eq!(exp(-200.0), 0.0);
        assert_eq!(sigmoid(f32::INFINITY), 1.0);
        assert_eq!(sigmoid(f32::NEG_INFINITY), 0.0);
        assert_eq!(sigmoid(0.0), 0.5);
        assert!(sigmoid(f32::NAN).is_nan());
        assert_eq!(atan2(0.0, 0.0), 0.0);
        assert!(atan2(f32::NAN, 1.0).is_nan());
        assert_eq!(nan_lowest(f32::NAN), f32::NEG_INFINITY);
        assert_eq!(nan_lowest(2.0), 2.0);
    }
}
