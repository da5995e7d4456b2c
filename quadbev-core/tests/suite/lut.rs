//! LUT: the kernel table's 256-entry table (generic; NEON on AArch64), out of place and in
//! place, against the reference on random tables and lengths (the NEON kernel's 16-element
//! chunks and its scalar tail), and every input value by hand.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::data;
use proptest::prelude::*;
use quadbev_core::kernels::lut::{self, Lut};
use quadbev_core::kernels::table::{Family, KernelTable, Target};

#[derive(Debug, Clone)]
pub struct LutCase {
    table: Vec<i8>,
    x: Vec<i8>,
    /// Output elements (the input's length, wrong now and then).
    out_len: usize,
}

impl LutCase {
    fn table(&self) -> Lut {
        let mut t = [0i8; 256];
        t.copy_from_slice(&self.table);
        t
    }
}

fn case() -> impl Strategy<Value = LutCase> {
    (
        proptest::collection::vec(any::<i8>(), 256),
        0usize..300,
        prop::bool::weighted(0.03),
    )
        .prop_flat_map(|(table, len, mismatch)| {
            data(len).prop_map(move |x| LutCase {
                table: table.clone(),
                x,
                out_len: len + usize::from(mismatch),
            })
        })
}

fn out_len(c: &LutCase) -> usize {
    c.out_len
}

const REFERENCE: Impl<LutCase, i8> = ("reference", |c, o| lut::apply_lut(&c.x, &c.table(), o));

/// Every LUT of the kernel table, out of place and in place (over a copy of the input,
/// published only when the lengths agree, as the out-of-place form refuses otherwise).
fn candidates() -> Vec<Candidate<LutCase, i8>> {
    let mut v = table_candidates("lut", Family::Lut, |t, c: &LutCase, o| {
        t.lut(&c.x, &c.table(), o)
    });
    let mut in_place = table_candidates("lut", Family::Lut, |t, c: &LutCase, o| {
        quadbev_core::error::check_len("lut output", c.x.len(), o.len())?;
        let mut x = c.x.clone();
        t.lut_in_place(&mut x, &c.table());
        o.copy_from_slice(&x);
        Ok(())
    });
    in_place
        .iter_mut()
        .for_each(|c| c.name.push_str("/in_place"));
    v.extend(in_place);
    v
}

fn run(cases: u32) {
    check_bit_exact(
        "lut",
        case(),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn lut_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn lut_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

/// Every input value, at lengths around the 16-element chunk, through every kernel this CPU
/// runs: the table `t[i] = 127 - i` (entry 0 for input -128), so input `x` gives `-1 - x`.
#[test]
fn every_input_value_through_every_lut_kernel() {
    let mut t = [0i8; 256];
    for (i, e) in t.iter_mut().enumerate() {
        *e = (127 - i as i32) as i8;
    }
    for len in [1usize, 15, 16, 17, 255, 256, 257, 1000] {
        let x: Vec<i8> = (0..len).map(|i| (i as i32 % 256 - 128) as i8).collect();
        let want: Vec<i8> = x.iter().map(|&v| -1 - v).collect();
        for &k in Target::current().kernels(Family::Lut) {
            if !k.available() {
                continue;
            }
            let table = KernelTable::portable().with(Family::Lut, k).unwrap();
            let mut got = vec![0x55i8; len];
            table.lut(&x, &t, &mut got).unwrap();
            assert_eq!(got, want, "{} len {len}", k.name());
            let mut y = x.clone();
            table.lut_in_place(&mut y, &t);
            assert_eq!(y, want, "{} in place len {len}", k.name());
        }
    }
}
