//! Bilinear grid resampling: the portable kernel against the reference.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::{data, rounding, scale, zero_point};
use proptest::prelude::*;
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::resample::{self, GridCoord, ResampleParams};
use quadbev_core::kernels::table::Family;
use quadbev_core::kernels::{portable, Nhwc};
use quadbev_core::Result;

#[derive(Debug, Clone)]
pub struct ResampleCase {
    shape: Nhwc,
    out_hw: (usize, usize),
    q: [(f64, i32); 2],
    align_corners: bool,
    rounding: Rounding,
    grid: Vec<[GridCoord; 2]>,
    input: Vec<i8>,
}

impl ResampleCase {
    fn params(&self) -> Result<ResampleParams> {
        let mut p = ResampleParams::from_scales(self.q[0], self.q[1], self.align_corners)?;
        p.rounding = self.rounding;
        Ok(p)
    }
}

fn coord() -> impl Strategy<Value = GridCoord> {
    prop_oneof![
        8 => (-85_000i32..85_000).prop_map(GridCoord::from_bits), // about [-1.3, 1.3]
        1 => any::<i32>().prop_map(GridCoord::from_bits),         // anywhere, mostly outside
        1 => (-4i32..=4).prop_map(|k| GridCoord::from_bits(k << 14)), // quarter steps
    ]
}

fn case() -> impl Strategy<Value = ResampleCase> {
    let q = || (scale(), zero_point());
    (
        1usize..=2,
        1usize..=8,
        1usize..=8,
        1usize..=80,
        1usize..=6,
        1usize..=6,
        [q(), q()],
        any::<bool>(),
        rounding(),
    )
        .prop_flat_map(|(n, h, w, c, oh, ow, q, align_corners, rounding)| {
            let shape = Nhwc::new(n, h, w, c);
            (
                proptest::collection::vec([coord(), coord()], n * oh * ow),
                data(n * h * w * c),
            )
                .prop_map(move |(grid, input)| ResampleCase {
                    shape,
                    out_hw: (oh, ow),
                    q,
                    align_corners,
                    rounding,
                    grid,
                    input,
                })
        })
}

fn out_len(c: &ResampleCase) -> usize {
    c.shape.n * c.out_hw.0 * c.out_hw.1 * c.shape.c
}

const REFERENCE: Impl<ResampleCase, i8> = ("reference", |c, o| {
    resample::resample_bilinear(
        &c.input,
        c.shape,
        &c.grid,
        c.out_hw.0,
        c.out_hw.1,
        &c.params()?,
        o,
    )
});
/// Every implementation of the kernel table (portable, AVX2 on x86-64).
fn candidates() -> Vec<Candidate<ResampleCase, i8>> {
    table_candidates(
        "resample_bilinear",
        Family::Resample,
        |t, c: &ResampleCase, o| {
            t.resample_bilinear(
                &c.input,
                c.shape,
                &c.grid,
                c.out_hw.0,
                c.out_hw.1,
                &c.params()?,
                o,
            )
        },
    )
}

fn run(cases: u32) {
    check_bit_exact(
        "resample_bilinear",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn resample_bilinear_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn resample_bilinear_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

#[test]
fn resample_bad_parameters() {
    let x = [0i8; 8];
    let s = Nhwc::new(1, 2, 2, 2);
    let grid = [[GridCoord::ZERO; 2]; 4];
    let p = ResampleParams::from_scales((0.1, 0), (0.1, 0), true).unwrap();
    let mut y = [0i8; 8];
    for f in [
        resample::resample_bilinear,
        portable::resample::resample_bilinear,
    ] {
        assert!(
            f(&x, Nhwc::new(1, 2, 2, 0), &grid, 2, 2, &p, &mut y).is_err(),
            "zero channels"
        );
        assert!(f(&x, s, &grid, 0, 2, &p, &mut y).is_err(), "zero output");
        assert!(
            f(&x, s, &grid[..3], 2, 2, &p, &mut y).is_err(),
            "short grid"
        );
        assert!(
            f(&x[..7], s, &grid, 2, 2, &p, &mut y).is_err(),
            "short input"
        );
        assert!(
            f(&x, s, &grid, 2, 2, &p, &mut y[..7]).is_err(),
            "short output"
        );
        assert!(
            f(&x, s, &grid, usize::MAX, 2, &p, &mut y).is_err(),
            "overflow"
        );
        let mut bad = p;
        bad.multiplier.multiplier = 3;
        assert!(
            f(&x, s, &grid, 2, 2, &bad, &mut y).is_err(),
            "bad multiplier"
        );
    }
}
