//! Concat: the table's kernel (portable: 256-entry tables for the requantized inputs) against
//! the reference, along channels and along a general axis, plus the two sides of the table
//! threshold by hand.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::{data, rounding, scale, zero_point};
use proptest::prelude::*;
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::concat::{self, ConcatInput, ConcatRequant};
use quadbev_core::kernels::portable;
use quadbev_core::kernels::table::Family;
use quadbev_core::Result;

#[derive(Debug, Clone)]
pub struct ConcatCase {
    /// `(data, axis_len, requant)` per input.
    inputs: Vec<(Vec<i8>, usize, ConcatRequant)>,
    outer: usize,
    inner: usize,
    zero_point: i32,
    rounding: Rounding,
    /// Output elements the case asks for (wrong now and then).
    out_len: usize,
}

impl ConcatCase {
    fn parts(&self) -> Vec<ConcatInput<'_>> {
        self.inputs
            .iter()
            .map(|(d, a, r)| ConcatInput {
                data: d,
                axis_len: *a,
                requant: *r,
            })
            .collect()
    }
}

/// An input's requantization: the identity, or from a random input scale and zero point to
/// the output's (1 in 8 cases an out-of-range zero point, which both must refuse).
fn requant(out: (f64, i32)) -> impl Strategy<Value = ConcatRequant> {
    prop_oneof![
        1 => Just(ConcatRequant::IDENTITY),
        3 => (scale(), zero_point()).prop_filter_map("scale ratio", move |q| {
            ConcatRequant::from_scales(q, out).ok()
        }),
    ]
}

fn case() -> impl Strategy<Value = ConcatCase> {
    (
        (scale(), zero_point()),
        rounding(),
        1usize..5,
        1usize..40,
        prop_oneof![3 => Just(1usize), 1 => 1usize..4],
        prop::bool::weighted(0.03),
    )
        .prop_flat_map(|(out, rounding, n, outer, inner, mismatch)| {
            let input = (1usize..20, requant(out)).prop_flat_map(move |(axis, rq)| {
                data(outer * axis * inner).prop_map(move |d| (d, axis, rq))
            });
            proptest::collection::vec(input, n).prop_map(move |inputs| {
                let total: usize = inputs.iter().map(|i| i.1).sum();
                ConcatCase {
                    inputs,
                    outer,
                    inner,
                    zero_point: out.1,
                    rounding,
                    out_len: outer * total * inner + usize::from(mismatch),
                }
            })
        })
}

fn out_len(c: &ConcatCase) -> usize {
    c.out_len
}

const REFERENCE: Impl<ConcatCase, i8> = ("reference", |c, o| {
    concat::concat(&c.parts(), c.outer, c.inner, c.zero_point, c.rounding, o)
});

/// The table's concat (channels: `inner = 1`, what the engine runs) and the portable general
/// axis form.
fn candidates() -> Vec<Candidate<ConcatCase, i8>> {
    let mut v = table_candidates("concat", Family::Concat, |t, c: &ConcatCase, o| {
        if c.inner != 1 {
            // The table runs channel concatenation only: the general axis below.
            return portable::concat::concat(
                &c.parts(),
                c.outer,
                c.inner,
                c.zero_point,
                c.rounding,
                o,
            );
        }
        t.concat_channels(&c.parts(), c.outer, c.zero_point, c.rounding, o)
    });
    v.push(Candidate::from((
        "portable_general_axis",
        (|c, o| portable::concat::concat(&c.parts(), c.outer, c.inner, c.zero_point, c.rounding, o))
            as fn(&ConcatCase, &mut [i8]) -> Result<()>,
    )));
    v
}

fn run(cases: u32) {
    check_bit_exact(
        "concat",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn concat_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn concat_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

/// A requantized input just below and at the table threshold (255 and 256 elements), at the
/// extremes of every value: both forms give the reference's bytes, and the requantization
/// is not the identity (hand-worked: s_in / s_out = 2, zero points 3 -> -5, so x = 127
/// saturates at 127 and x = -128 at -128).
#[test]
fn concat_per_element_and_table_forms_agree_at_the_threshold() {
    let r = ConcatRequant::from_scales((0.2, 3), (0.1, -5)).unwrap();
    assert!(!r.identity);
    assert_eq!(r.apply(127, -5, Rounding::Double), 127);
    assert_eq!(r.apply(-128, -5, Rounding::Double), -128);
    assert_eq!(r.apply(3, -5, Rounding::Double), -5);
    assert_eq!(r.apply(10, -5, Rounding::Double), 9);
    for pixels in [255usize, 256, 300] {
        let a: Vec<i8> = (0..pixels).map(|i| (i as i32 % 256 - 128) as i8).collect();
        let b: Vec<i8> = a.iter().map(|&x| x.wrapping_mul(3)).collect();
        let inputs = [
            ConcatInput {
                data: &a,
                axis_len: 1,
                requant: r,
            },
            ConcatInput {
                data: &b,
                axis_len: 1,
                requant: ConcatRequant::IDENTITY,
            },
        ];
        let mut want = vec![0i8; 2 * pixels];
        let mut got = vec![0x55i8; 2 * pixels];
        concat::concat_channels(&inputs, pixels, -5, Rounding::Double, &mut want).unwrap();
        portable::concat::concat_channels(&inputs, pixels, -5, Rounding::Double, &mut got).unwrap();
        assert_eq!(got, want, "{pixels} pixels");
        assert_eq!(want[1], b[0]);
        assert_eq!(want[0], r.apply(a[0], -5, Rounding::Double));
    }
}
