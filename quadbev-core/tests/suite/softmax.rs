//! Softmax: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::data;
use proptest::prelude::*;
use quadbev_core::kernels::axis::AxisLayout;
use quadbev_core::kernels::portable;
use quadbev_core::kernels::softmax::{self, SoftmaxParams};
use quadbev_core::kernels::table::Family;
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

const REFERENCE: Impl<SoftmaxCase, i8> = ("reference", |c, o| {
    softmax::softmax(&c.input, c.layout, &c.params()?, o)
});
/// Every implementation of the kernel table (portable, AVX2 on x86-64).
fn candidates() -> Vec<Candidate<SoftmaxCase, i8>> {
    table_candidates("softmax", Family::Softmax, |t, c: &SoftmaxCase, o| {
        t.softmax(&c.input, c.layout, &c.params()?, o)
    })
}

fn run(cases: u32) {
    check_bit_exact(
        "softmax",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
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
