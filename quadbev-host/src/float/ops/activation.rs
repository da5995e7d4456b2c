//! f32 element-wise activations.

use crate::graph::Activation;

/// One activation applied to one value.
#[inline]
pub fn apply(a: Activation, x: f32) -> f32 {
    match a {
        Activation::Relu => x.max(0.0),
        Activation::Silu => x / (1.0 + (-x).exp()),
        Activation::LeakyRelu(alpha) => {
            if x >= 0.0 {
                x
            } else {
                alpha * x
            }
        }
        Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        // ln(1 + e^x) = max(x, 0) + ln(1 + e^-|x|): no overflow for large |x|.
        Activation::Softplus => x.max(0.0) + (-x.abs()).exp().ln_1p(),
        Activation::HardSigmoid { alpha, beta } => (alpha * x + beta).clamp(0.0, 1.0),
        // ONNX's definition: x * max(0, min(1, alpha * x + beta)), alpha = 1/6, beta = 0.5.
        Activation::HardSwish => x * (x * (1.0 / 6.0) + 0.5).clamp(0.0, 1.0),
    }
}

/// The activation applied in place.
pub fn activation(a: Activation, x: &mut [f32]) {
    for v in x {
        *v = apply(a, *v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked_values() {
        let mut x = [-2.0, 0.0, 3.0];
        activation(Activation::Relu, &mut x);
        assert_eq!(x, [0.0, 0.0, 3.0]);
        let mut x = [-2.0, 3.0];
        activation(Activation::LeakyRelu(0.1), &mut x);
        assert_eq!(x, [-0.2, 3.0]);
        assert_eq!(apply(Activation::Sigmoid, 0.0), 0.5);
        assert!((apply(Activation::Sigmoid, 2.0) - 0.880_797_1).abs() < 1e-6);
        assert_eq!(apply(Activation::Silu, 0.0), 0.0);
        assert!((apply(Activation::Silu, 2.0) - 2.0 * 0.880_797_1).abs() < 1e-6);
        assert!((apply(Activation::Softplus, 0.0) - std::f32::consts::LN_2).abs() < 1e-7);
        assert!((apply(Activation::Softplus, 1.0) - 1.313_261_7).abs() < 1e-6);
        assert_eq!(apply(Activation::Softplus, 100.0), 100.0);
        assert!(apply(Activation::Softplus, -100.0) > 0.0);
        assert!(apply(Activation::Softplus, -100.0) < 1e-40);
    }
}
