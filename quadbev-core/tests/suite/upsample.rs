//! Bilinear upsampling: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::data;
use proptest::prelude::*;
use quadbev_core::kernels::table::Family;
use quadbev_core::kernels::upsample::{self, upsample_shape};
use quadbev_core::kernels::{portable, Nhwc};

#[derive(Debug, Clone)]
pub struct UpsampleCase {
    shape: Nhwc,
    factor: (usize, usize),
    align_corners: bool,
    input: Vec<i8>,
}

fn case() -> impl Strategy<Value = UpsampleCase> {
    let factor = prop_oneof![Just(2usize), Just(4), 0usize..=5];
    (
        1usize..=2,
        1usize..=7,
        1usize..=7,
        1usize..=20,
        factor.clone(),
        factor,
        any::<bool>(),
    )
        .prop_flat_map(|(n, h, w, c, fh, fw, align_corners)| {
            let shape = Nhwc::new(n, h, w, c);
            data(n * h * w * c).prop_map(move |input| UpsampleCase {
                shape,
                factor: (fh, fw),
                align_corners,
                input,
            })
        })
}

fn out_len(c: &UpsampleCase) -> usize {
    upsample_shape(c.shape, c.factor.0, c.factor.1)
        .and_then(|s| s.len())
        .unwrap_or(0)
}

const REFERENCE: Impl<UpsampleCase, i8> = ("reference", |c, o| {
    upsample::upsample_bilinear(
        &c.input,
        c.shape,
        c.factor.0,
        c.factor.1,
        c.align_corners,
        o,
    )
});
/// Every implementation of the kernel table (portable, AVX2 on x86-64).
fn candidates() -> Vec<Candidate<UpsampleCase, i8>> {
    table_candidates(
        "upsample_bilinear",
        Family::UpsampleBilinear,
        |t, c: &UpsampleCase, o| {
            t.upsample_bilinear(
                &c.input,
                c.shape,
                c.factor.0,
                c.factor.1,
                c.align_corners,
                o,
            )
        },
    )
}

fn run(cases: u32) {
    check_bit_exact(
        "upsample_bilinear",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn upsample_bilinear_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn upsample_bilinear_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

#[test]
fn upsample_bad_parameters() {
    let x = [0i8; 8];
    let mut y = [0i8; 32];
    let s = Nhwc::new(1, 2, 2, 2);
    for f in [
        upsample::upsample_bilinear,
        portable::upsample::upsample_bilinear,
    ] {
        assert!(f(&x, s, 0, 2, false, &mut y).is_err(), "zero factor");
        assert!(
            f(&x, Nhwc::new(1, 2, 2, 0), 2, 2, false, &mut y).is_err(),
            "zero channels"
        );
        assert!(f(&x[..7], s, 2, 2, true, &mut y).is_err(), "short input");
        assert!(f(&x, s, 2, 2, true, &mut y[..31]).is_err(), "short output");
        assert!(
            f(&x, s, usize::MAX / 2, 2, true, &mut y).is_err(),
            "overflow"
        );
    }
    assert!(upsample::upsample_nearest(&x, s, 2, 2, &mut y[..31]).is_err());
}
