//! Builders of the core's 256-entry int8 -> int8 tables ([`quadbev_core::kernels::lut`]).
//!
//! Entry `i` (input `x = i - 128`) is `quantize_out(f(dequantize_in(x)))`:
//! `dequantize_in(x) = s_in * (x - zp_in)` and `quantize_out(v) = clamp(round(v / s_out) +
//! zp_out, -128, 127)` with `round` half away from zero, all in `f64`. The table is exact: it is
//! the best int8 result for every int8 input.

use crate::error::{Error, Result};
use quadbev_core::kernels::lut::Lut;

/// The quantization of one int8 tensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quant {
    /// Scale (> 0).
    pub scale: f64,
    /// Zero point, in `[-128, 127]`.
    pub zero_point: i32,
}

impl Quant {
    /// A quantization, checked.
    pub fn new(scale: f64, zero_point: i32) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::invalid(format!(
                "scale {scale} must be finite and > 0"
            )));
        }
        if !(-128..=127).contains(&zero_point) {
            return Err(Error::invalid(format!(
                "zero point {zero_point} outside [-128, 127]"
            )));
        }
        Ok(Self { scale, zero_point })
    }

    /// The real value of `x`.
    pub fn dequantize(&self, x: i8) -> f64 {
        self.scale * (x as i32 - self.zero_point) as f64
    }

    /// The nearest int8 of `v` (half away from zero, saturated); `None` for NaN.
    pub fn quantize(&self, v: f64) -> Option<i8> {
        let q = (v / self.scale).round() + self.zero_point as f64;
        if q.is_nan() {
            None
        } else {
            Some(q.clamp(-128.0, 127.0) as i8)
        }
    }
}

/// The table of `f` from `input` to `output` quantization. Errors if `f` returns NaN on an
/// input (infinities saturate).
pub fn build_lut(f: impl Fn(f64) -> f64, input: Quant, output: Quant) -> Result<Lut> {
    Quant::new(input.scale, input.zero_point)?;
    Quant::new(output.scale, output.zero_point)?;
    let mut t = [0i8; 256];
    for (i, e) in t.iter_mut().enumerate() {
        let x = (i as i32 - 128) as i8;
        let v = input.dequantize(x);
        *e = output
            .quantize(f(v))
            .ok_or_else(|| Error::invalid(format!("table function is NaN at {v}")))?;
    }
    Ok(t)
}

/// `1 / (1 + e^-x)`.
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `ln(1 + e^x)`, computed without overflow.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `x * sigmoid(x)`.
pub fn silu(x: f64) -> f64 {
    x * sigmoid(x)
}

/// `max(0, min(1, alpha x + beta))`.
pub fn hard_sigmoid(x: f64, alpha: f64, beta: f64) -> f64 {
    (alpha * x + beta).clamp(0.0, 1.0)
}

/// `x * max(0, min(1, x / 6 + 1/2))`.
pub fn hard_swish(x: f64) -> f64 {
    x * hard_sigmoid(x, 1.0 / 6.0, 0.5)
}

/// The sigmoid table (detection heatmaps, map classes).
pub fn sigmoid_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(sigmoid, input, output)
}

/// The softplus table (occupancy MLP).
pub fn softplus_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(softplus, input, output)
}

/// The SiLU table.
pub fn silu_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(silu, input, output)
}

/// The ReLU table (a requantizing ReLU; with equal quantization prefer a fused clamp).
pub fn relu_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(|x| x.max(0.0), input, output)
}

/// The `exp` table (detection box sizes are `exp` of a log size).
pub fn exp_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(f64::exp, input, output)
}

/// The `tanh` table.
pub fn tanh_lut(input: Quant, output: Quant) -> Result<Lut> {
    build_lut(f64::tanh, input, output)
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadbev_core::kernels::lut::{apply_lut, lut_index};

    fn q(s: f64, z: i32) -> Quant {
        Quant::new(s, z).unwrap()
    }

    #[test]
    fn every_entry_is_the_quantized_function() {
        let input = q(0.05, -10);
        let out = q(1.0 / 256.0, -128);
        type Builder = fn(Quant, Quant) -> Result<Lut>;
        type Case = (&'static str, Builder, fn(f64) -> f64);
        let cases: [Case; 4] = [
            ("sigmoid", sigmoid_lut, sigmoid),
            ("softplus", softplus_lut, softplus),
            ("silu", silu_lut, silu),
            ("tanh", tanh_lut, f64::tanh),
        ];
        for (name, build, f) in cases {
            let t = build(input, out).unwrap();
            for x in -128i8..=127 {
                let v = 0.05 * (x as i32 + 10) as f64;
                let want = ((f(v) * 256.0).round() - 128.0).clamp(-128.0, 127.0) as i8;
                assert_eq!(t[lut_index(x)], want, "{name}({x})");
            }
        }
    }

    #[test]
    fn hand_worked_entries() {
        // sigmoid at s_in 0.1, zp 0 -> s_out 1/256, zp -128: x = 0 -> 0.5 -> 128 - 128 = 0;
        // x = 127 -> sigmoid(12.7) = 0.999997 -> 256 - 128 = 128 -> clamped 127;
        // x = -128 -> sigmoid(-12.8) = 2.8e-6 -> -128.
        let t = sigmoid_lut(q(0.1, 0), q(1.0 / 256.0, -128)).unwrap();
        assert_eq!(t[lut_index(0)], 0);
        assert_eq!(t[lut_index(127)], 127);
        assert_eq!(t[lut_index(-128)], -128);
        // ReLU with output zp 5, same scale: max(x, 0) + 5, saturated at 127.
        let r = relu_lut(q(0.2, 0), q(0.2, 5)).unwrap();
        assert_eq!(r[lut_index(-7)], 5);
        assert_eq!(r[lut_index(7)], 12);
        assert_eq!(r[lut_index(125)], 127);
        // softplus(0) = ln 2 = 0.6931 at 0.01 -> 69.31 -> 69.
        let sp = softplus_lut(q(0.1, 0), q(0.01, 0)).unwrap();
        assert_eq!(sp[lut_index(0)], 69);
        // exp at 0.02: x = 50 -> e^1 = 2.718 / 0.05 = 54.4 -> 54.
        let e = exp_lut(q(0.02, 0), q(0.05, 0)).unwrap();
        assert_eq!(e[lut_index(50)], 54);
        // Half away from zero: identity from scale 0.5 to 1: x = 3 -> 1.5 -> 2, x = -3 -> -2.
        let id = build_lut(|v| v, q(0.5, 0), q(1.0, 0)).unwrap();
        assert_eq!((id[lut_index(3)], id[lut_index(-3)]), (2, -2));
        let mut y = [0i8; 2];
        apply_lut(&[3, -3], &id, &mut y).unwrap();
        assert_eq!(y, [2, -2]);
    }

    #[test]
    fn errors() {
        assert!(Quant::new(0.0, 0).is_err());
        assert!(Quant::new(0.1, 128).is_err());
        assert!(build_lut(|_| f64::NAN, q(0.1, 0), q(0.1, 0)).is_err());
        let bad = Quant {
            scale: -1.0,
            zero_point: 0,
        };
        assert!(build_lut(sigmoid, bad, q(0.1, 0)).is_err());
        // Infinity saturates.
        let t = build_lut(|_| f64::INFINITY, q(0.1, 0), q(0.1, 0)).unwrap();
        assert!(t.iter().all(|&v| v == 127));
    }
}
