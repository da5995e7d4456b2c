//! Max pool: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::{clamp, data};
use proptest::prelude::*;
use quadbev_core::kernels::pool::{self, PoolParams};
use quadbev_core::kernels::table::Family;
use quadbev_core::kernels::{portable, Clamp, Nhwc};

#[derive(Debug, Clone)]
pub struct PoolCase {
    shape: Nhwc,
    params: PoolParams,
    input: Vec<i8>,
}

fn params() -> impl Strategy<Value = PoolParams> {
    let general = (
        1usize..=4,
        1usize..=4,
        1usize..=3,
        1usize..=3,
        [0usize..=3, 0..=3, 0..=3, 0..=3],
        clamp(),
    )
        .prop_map(|(kh, kw, sh, sw, [pt, pb, pl, pr], clamp)| PoolParams {
            kernel_h: kh,
            kernel_w: kw,
            stride_h: sh,
            stride_w: sw,
            // Mostly valid (pad < kernel); sometimes not, which both must reject.
            pad_top: pt % (kh + 1),
            pad_bottom: pb % (kh + 1),
            pad_left: pl % (kw + 1),
            pad_right: pr % (kw + 1),
            clamp,
        });
    prop_oneof![2 => general, 1 => Just(PoolParams::PEAK_3X3)]
}

fn case() -> impl Strategy<Value = PoolCase> {
    // Small channel counts, and wide ones that split a row into several buffer runs or
    // exceed the optimized kernel's 2 KiB vertical buffer (kernel_w * c > 2048).
    let dims = prop_oneof![
        4 => (1usize..=2, 1usize..=9, 1usize..=9, 1usize..=24),
        1 => (Just(1usize), 1usize..=4, 1usize..=12, 150usize..=700),
    ];
    (dims, params()).prop_flat_map(|((n, h, w, c), params)| {
        let shape = Nhwc::new(n, h, w, c);
        data(n * h * w * c).prop_map(move |input| PoolCase {
            shape,
            params,
            input,
        })
    })
}

fn out_len(c: &PoolCase) -> usize {
    c.params
        .output_shape(c.shape)
        .and_then(|s| s.len())
        .unwrap_or(0)
}

const REFERENCE: Impl<PoolCase, i8> = ("reference", |c, o| {
    pool::max_pool(&c.input, c.shape, &c.params, o)
});
/// Every implementation of the kernel table (portable, AVX2 on x86-64).
fn candidates() -> Vec<Candidate<PoolCase, i8>> {
    table_candidates("max_pool", Family::MaxPool, |t, c: &PoolCase, o| {
        t.max_pool(&c.input, c.shape, &c.params, o)
    })
}

fn run(cases: u32) {
    check_bit_exact(
        "max_pool",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn max_pool_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn max_pool_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

#[test]
fn max_pool_bad_parameters() {
    let x = [0i8; 16];
    let mut y = [0i8; 16];
    let s = Nhwc::new(1, 4, 4, 1);
    let kernels = [pool::max_pool, portable::pool::max_pool, pool::avg_pool];
    for f in kernels {
        let mut p = PoolParams::PEAK_3X3;
        p.stride_h = 0;
        assert!(f(&x, s, &p, &mut y).is_err(), "zero stride");
        assert!(
            f(&x, Nhwc::new(1, 4, 4, 0), &PoolParams::PEAK_3X3, &mut y).is_err(),
            "zero channels"
        );
        assert!(
            f(&x[..15], s, &PoolParams::PEAK_3X3, &mut y).is_err(),
            "short input"
        );
        assert!(
            f(&x, s, &PoolParams::PEAK_3X3, &mut y[..15]).is_err(),
            "short output"
        );
        assert!(
            f(
                &x,
                Nhwc::new(1 << 40, 1 << 20, 1 << 10, 1),
                &PoolParams::PEAK_3X3,
                &mut y
            )
            .is_err(),
            "overflow"
        );
        let mut p = PoolParams::PEAK_3X3;
        p.clamp = Clamp { min: 1, max: 0 };
        assert!(f(&x, s, &p, &mut y).is_err(), "bad clamp");
    }
}
