//! Strategies shared by the kernel families: int8 data with extra weight on the extremes (where
//! saturation and ties live), quantizations and rounding modes.

use proptest::prelude::*;
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::Clamp;

/// One int8 value, biased towards -128, 127 and 0.
pub fn int8() -> impl Strategy<Value = i8> {
    prop_oneof![8 => any::<i8>(), 1 => Just(i8::MIN), 1 => Just(i8::MAX), 1 => Just(0i8)]
}

/// `len` int8 values.
pub fn data(len: usize) -> impl Strategy<Value = Vec<i8>> {
    proptest::collection::vec(int8(), len)
}

/// A scale between 2^-10 and 2 (log-uniform).
pub fn scale() -> impl Strategy<Value = f64> {
    (-10.0f64..1.0).prop_map(f64::exp2)
}

/// A zero point.
pub fn zero_point() -> impl Strategy<Value = i32> {
    prop_oneof![4 => -128i32..=127, 1 => Just(0), 1 => Just(-128)]
}

/// A rounding mode (mostly the default).
pub fn rounding() -> impl Strategy<Value = Rounding> {
    prop_oneof![3 => Just(Rounding::Double), 1 => Just(Rounding::Single)]
}

/// A fused clamp: none, ReLU-like, or an arbitrary (possibly invalid, min > max) range.
pub fn clamp() -> impl Strategy<Value = Clamp> {
    prop_oneof![
        4 => Just(Clamp::NONE),
        2 => int8().prop_map(|min| Clamp { min, max: 127 }),
        1 => (int8(), int8()).prop_map(|(min, max)| Clamp { min, max }),
    ]
}
