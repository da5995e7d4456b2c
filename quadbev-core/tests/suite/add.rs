//! Add: the portable kernel (out of place and in place) against the reference, and the
//! quantized result against the float add.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::{clamp, data, rounding, scale, zero_point};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::add::{self, AddParams};
use quadbev_core::kernels::table::Family;
use quadbev_core::kernels::{portable, Clamp};
use quadbev_core::Result;

#[derive(Debug, Clone)]
pub struct AddCase {
    q: [(f64, i32); 3],
    clamp: Clamp,
    rounding: Rounding,
    a: Vec<i8>,
    b: Vec<i8>,
}

impl AddCase {
    fn params(&self) -> Result<AddParams> {
        let mut p = AddParams::from_scales(self.q[0], self.q[1], self.q[2], self.clamp)?;
        p.rounding = self.rounding;
        Ok(p)
    }
}

fn case() -> impl Strategy<Value = AddCase> {
    let q = || (scale(), zero_point());
    (
        [q(), q(), q()],
        clamp(),
        rounding(),
        0usize..300,
        prop::bool::weighted(0.03),
    )
        .prop_flat_map(|(q, clamp, rounding, len, mismatch)| {
            let lb = if mismatch { len + 1 } else { len };
            (data(len), data(lb)).prop_map(move |(a, b)| AddCase {
                q,
                clamp,
                rounding,
                a,
                b,
            })
        })
}

fn out_len(c: &AddCase) -> usize {
    c.a.len()
}

fn in_place(
    f: fn(&mut [i8], &[i8], &AddParams) -> Result<()>,
    c: &AddCase,
    o: &mut [i8],
) -> Result<()> {
    // Work on a copy of input 1, published only on success (the reference leaves the output
    // untouched on error).
    let mut a = c.a.clone();
    f(&mut a, &c.b, &c.params()?)?;
    o.copy_from_slice(&a);
    Ok(())
}

const REFERENCE: Impl<AddCase, i8> = ("reference", |c, o| add::add(&c.a, &c.b, &c.params()?, o));
const IN_PLACE: &[Impl<AddCase, i8>] = &[
    ("reference_in_place", |c, o| {
        in_place(add::add_in_place, c, o)
    }),
    ("portable_in_place", |c, o| {
        in_place(portable::add::add_in_place, c, o)
    }),
];

/// Every add of the kernel table (portable, AVX2 on x86-64), then the in-place forms: the
/// plain ones, the table's (what the engine runs when an add overwrites its input 1), and the
/// table's over input 2 (the exchanged add, `AddParams::swapped`).
fn candidates() -> Vec<Candidate<AddCase, i8>> {
    let mut v = table_candidates("add", Family::Add, |t, c: &AddCase, o| {
        t.add(&c.a, &c.b, &c.params()?, o)
    });
    v.extend(IN_PLACE.iter().map(|&i| Candidate::from(i)));
    let mut over_a = table_candidates("add", Family::Add, |t, c: &AddCase, o| {
        let mut a = c.a.clone();
        t.add_in_place(&mut a, &c.b, &c.params()?)?;
        o.copy_from_slice(&a);
        Ok(())
    });
    let mut over_b = table_candidates("add", Family::Add, |t, c: &AddCase, o| {
        let mut b = c.b.clone();
        t.add_in_place(&mut b, &c.a, &c.params()?.swapped())?;
        o.copy_from_slice(&b);
        Ok(())
    });
    over_a
        .iter_mut()
        .for_each(|c| c.name.push_str("/in_place_over_1"));
    over_b
        .iter_mut()
        .for_each(|c| c.name.push_str("/in_place_over_2"));
    v.extend(over_a);
    v.extend(over_b);
    v
}

fn run(cases: u32) {
    check_bit_exact(
        "add",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn add_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn add_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

/// The int8 add against the float add of the dequantized inputs, quantized to the output grid
/// (half away from zero, clamped): at most 1 LSB on every element.
#[test]
fn add_within_one_lsb_of_float() {
    let strategy = (
        [
            (scale(), zero_point()),
            (scale(), zero_point()),
            (scale(), zero_point()),
        ],
        data(256),
        data(256),
    );
    let config = Config {
        cases: harness::cases(harness::DEFAULT_CASES),
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha));
    let worst = std::cell::Cell::new(0i32);
    runner
        .run(&strategy, |(q, a, b)| {
            let p = match AddParams::from_scales(q[0], q[1], q[2], Clamp::NONE) {
                Ok(p) => p,
                Err(_) => return Ok(()), // output scale 2^20 finer than the inputs
            };
            let mut y = vec![0i8; a.len()];
            add::add(&a, &b, &p, &mut y).unwrap();
            for i in 0..a.len() {
                let f =
                    q[0].0 * (a[i] as i32 - q[0].1) as f64 + q[1].0 * (b[i] as i32 - q[1].1) as f64;
                let want = ((f / q[2].0).round() + q[2].1 as f64).clamp(-128.0, 127.0) as i32;
                let err = (y[i] as i32 - want).abs();
                worst.set(worst.get().max(err));
                prop_assert!(
                    err <= 1,
                    "{a:?} {b:?} {q:?}: element {i}: {} vs float {want}",
                    y[i]
                );
            }
            Ok(())
        })
        .unwrap();
    assert!(worst.get() <= 1);
}

#[test]
fn add_bad_parameters() {
    let p = AddParams::from_scales((0.1, 0), (0.1, 0), (0.1, 0), Clamp::NONE).unwrap();
    let mut o = [0i8; 4];
    for f in [add::add, portable::add::add] {
        assert!(f(&[0; 4], &[0; 3], &p, &mut o).is_err());
        assert!(f(&[0; 4], &[0; 4], &p, &mut o[..3]).is_err());
        let mut bad = p;
        bad.output_zero_point = 128;
        assert!(f(&[0; 4], &[0; 4], &bad, &mut o).is_err());
    }
    for f in [add::add_in_place, portable::add::add_in_place] {
        assert!(f(&mut o, &[0; 3], &p).is_err());
    }
}
