//! Bilinear upsampling: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, Impl};
use crate::strategies::data;
use proptest::prelude::*;
use quadbev_core::kernels::upsample::{self, upsample_shape};
use quadbev_core::kernels::{portable, Nhwc};
use quadbev_core::Result;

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

/// The AVX2 build of the portable kernel when the CPU has AVX2 (else the portable kernel).
#[cfg(target_arch = "x86_64")]
fn avx2(c: &UpsampleCase, o: &mut [i8]) -> Result<()> {
    if std::is_x86_feature_detected!("avx2") {
        // Safety: AVX2 support was just detected.
        unsafe {
            quadbev_core::kernels::x86_64::upsample::upsample_bilinear_avx2(
                &c.input,
                c.shape,
                c.factor.0,
                c.factor.1,
                c.align_corners,
                o,
            )
        }
    } else {
        portable::upsample::upsample_bilinear(
            &c.input,
            c.shape,
            c.factor.0,
            c.factor.1,
            c.align_corners,
            o,
        )
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn avx2(c: &UpsampleCase, o: &mut [i8]) -> Result<()> {
    portable::upsample::upsample_bilinear(
        &c.input,
        c.shape,
        c.factor.0,
        c.factor.1,
        c.align_corners,
        o,
    )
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
const CANDIDATES: &[Impl<UpsampleCase, i8>] = &[
    ("portable", |c, o| {
        portable::upsample::upsample_bilinear(
            &c.input,
            c.shape,
            c.factor.0,
            c.factor.1,
            c.align_corners,
            o,
        )
    }),
    ("avx2", avx2),
];

fn run(cases: u32) {
    check_bit_exact(
        "upsample_bilinear",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        CANDIDATES,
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
