//! Softmax: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, Impl};
use crate::strategies::data;
use proptest::prelude::*;
use quadbev_core::kernels::axis::AxisLayout;
use quadbev_core::kernels::portable;
use quadbev_core::kernels::softmax::{self, SoftmaxParams};
use quadbev_core::Result;

#[derive(Debug, Clone)]
pub struct SoftmaxCase {
    layout: AxisLayout,
    input_scale: f64,
    beta: f64,
    input: Vec<i8>,
}

impl SoftmaxCase {
    fn params(&self) -> Result<SoftmaxParams> {
        SoftmaxParams::from_scale(self.input_scale, self.beta)
    }
}

fn case() -> impl Strategy<Value = SoftmaxCase> {
    let axis = prop_oneof![1 => Just(118usize), 4 => 1usize..=140];
    let inner = prop_oneof![3 => Just(1usize), 1 => 1usize..=4];
    let beta = prop_oneof![3 => Just(1.0f64), 1 => 0.25f64..4.0];
    (
        1usize..=5,
        axis,
        inner,
        (-8.0f64..0.0).prop_map(f64::exp2),
        beta,
    )
        .prop_flat_map(|(outer, axis, inner, input_scale, beta)| {
            let layout = AxisLayout::new(outer, axis, inner);
            data(outer * axis * inner).prop_map(move |input| SoftmaxCase {
                layout,
                input_scale,
                beta,
                input,
            })
        })
}

fn out_len(c: &SoftmaxCase) -> usize {
    c.input.len()
}

/// The AVX2 build of the portable kernel when the CPU has AVX2 (else the portable kernel).
#[cfg(target_arch = "x86_64")]
fn avx2(c: &SoftmaxCase, o: &mut [i8]) -> Result<()> {
    if std::is_x86_feature_detected!("avx2") {
        // Safety: AVX2 support was just detected.
        unsafe {
            quadbev_core::kernels::x86_64::softmax::softmax_avx2(
                &c.input,
                c.layout,
                &c.params()?,
                o,
            )
        }
    } else {
        portable::softmax::softmax(&c.input, c.layout, &c.params()?, o)
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn avx2(c: &SoftmaxCase, o: &mut [i8]) -> Result<()> {
    portable::softmax::softmax(&c.input, c.layout, &c.params()?, o)
}

const REFERENCE: Impl<SoftmaxCase, i8> = ("reference", |c, o| {
    softmax::softmax(&c.input, c.layout, &c.params()?, o)
});
const CANDIDATES: &[Impl<SoftmaxCase, i8>] = &[
    ("portable", |c, o| {
        portable::softmax::softmax(&c.input, c.layout, &c.params()?, o)
    }),
    ("avx2", avx2),
];

fn run(cases: u32) {
    check_bit_exact(
        "softmax",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        CANDIDATES,
    );
}

#[test]
fn softmax_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn softmax_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

#[test]
fn softmax_bad_parameters() {
    let p = SoftmaxParams::from_scale(0.1, 1.0).unwrap();
    let x = [0i8; 8];
    let mut y = [0i8; 8];
    for f in [softmax::softmax, portable::softmax::softmax] {
        assert!(
            f(&x, AxisLayout::new(2, 0, 4), &p, &mut y).is_err(),
            "zero axis"
        );
        assert!(
            f(&x[..7], AxisLayout::new(2, 4, 1), &p, &mut y).is_err(),
            "short input"
        );
        assert!(
            f(&x, AxisLayout::new(2, 4, 1), &p, &mut y[..7]).is_err(),
            "short output"
        );
        assert!(
            f(&x, AxisLayout::new(usize::MAX, 4, 2), &p, &mut y).is_err(),
            "overflow"
        );
        assert!(
            f(&x, AxisLayout::new(1, 5000, 1), &p, &mut y).is_err(),
            "axis too long"
        );
    }
}
