//! `verify` accepts valid plans and rejects each kind of broken plan with the right error;
//! `verify_with_scratch` gives the same result on every case.

use memory_plan::{
    verify, verify_scratch_len, verify_with_scratch, Error, Placement, Pool, Problem, Tensor,
};

const POOLS: [Pool; 2] = [Pool { capacity: 256 }, Pool { capacity: 1024 }];

fn at(offset: usize, pool: usize) -> Placement {
    Placement { offset, pool }
}

/// `verify`'s result, after asserting that `verify_with_scratch` agrees.
fn check(ts: &[Tensor], out: &[Placement]) -> Result<(), Error> {
    let problem = Problem {
        tensors: ts,
        pools: &POOLS,
    };
    let reference = verify(&problem, out);
    let mut scratch = vec![0usize; verify_scratch_len(ts.len())];
    assert_eq!(verify_with_scratch(&problem, out, &mut scratch), reference);
    reference
}

/// t0 and t1 meet at step 1; t2 meets neither (steps 3..=4).
const TS: [Tensor; 3] = [
    Tensor::new(64, 16, 0, 1),
    Tensor::new(64, 16, 1, 2),
    Tensor::new(64, 16, 3, 4),
];

#[test]
fn valid_plan_passes() {
    // t2 reuses t0's bytes: they never meet.
    assert_eq!(check(&TS, &[at(0, 0), at(64, 0), at(0, 0)]), Ok(()));
    // The same offsets in different pools never overlap.
    assert_eq!(check(&TS, &[at(0, 0), at(0, 1), at(0, 0)]), Ok(()));
}

#[test]
fn overlap_in_time_and_bytes_is_rejected() {
    assert_eq!(
        check(&TS, &[at(0, 0), at(48, 0), at(0, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    assert_eq!(
        check(&TS, &[at(64, 0), at(0, 0), at(96, 0)]),
        Ok(()),
        "t2 may reuse bytes of t0: they never meet"
    );
    // Touching ranges are fine, one byte more is not (alignment 1 to probe single bytes).
    let ts = [Tensor::new(10, 1, 0, 0), Tensor::new(10, 1, 0, 0)];
    assert_eq!(check(&ts, &[at(0, 0), at(10, 0)]), Ok(()));
    assert_eq!(
        check(&ts, &[at(0, 0), at(9, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    // A persistent tensor meets everything.
    let ts = [Tensor::new(10, 1, 7, 7), Tensor::persistent(10, 1)];
    assert_eq!(
        check(&ts, &[at(5, 0), at(0, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    // Zero-size tensors own no byte.
    let ts = [Tensor::new(0, 1, 0, 0), Tensor::new(10, 1, 0, 0)];
    assert_eq!(check(&ts, &[at(5, 0), at(0, 0)]), Ok(()));
}

#[test]
fn in_place_pair_may_share_only_exactly() {
    let ts = [
        Tensor::new(32, 4, 0, 1),
        Tensor::new(32, 4, 1, 2).overwriting(0),
        Tensor::new(32, 4, 1, 2),
    ];
    assert_eq!(check(&ts, &[at(0, 0), at(0, 0), at(32, 0)]), Ok(()));
    // Shifted by one word, the output would clobber elements not yet read.
    assert_eq!(
        check(&ts, &[at(0, 0), at(4, 0), at(64, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    // An undeclared pair may not share, even exactly.
    assert_eq!(
        check(&ts, &[at(0, 0), at(32, 0), at(0, 0)]),
        Err(Error::Overlap { a: 0, b: 2 })
    );
}

#[test]
fn out_of_pool_is_rejected() {
    assert_eq!(
        check(&TS, &[at(0, 0), at(64, 0), at(192 + 16, 0)]),
        Err(Error::OutOfPool {
            tensor: 2,
            pool: 0,
            capacity: 256
        })
    );
    // Ending exactly at the capacity is inside.
    assert_eq!(check(&TS, &[at(0, 0), at(64, 0), at(192, 0)]), Ok(()));
    // An offset whose end overflows is out of the pool, not a wrap.
    let far = usize::MAX & !15;
    assert_eq!(
        check(&TS, &[at(far, 0), at(64, 0), at(0, 0)]),
        Err(Error::OutOfPool {
            tensor: 0,
            pool: 0,
            capacity: 256
        })
    );
}

#[test]
fn wrong_pool_is_rejected() {
    assert_eq!(
        check(&TS, &[at(0, 2), at(64, 0), at(0, 0)]),
        Err(Error::WrongPool { tensor: 0, pool: 2 })
    );
    // A tensor that prefers the slow pool may not take the fast one.
    let ts = [Tensor::new(8, 1, 0, 0).in_pool(1)];
    assert_eq!(
        check(&ts, &[at(0, 0)]),
        Err(Error::WrongPool { tensor: 0, pool: 0 })
    );
    assert_eq!(check(&ts, &[at(0, 1)]), Ok(()));
}

#[test]
fn misalignment_is_rejected() {
    assert_eq!(
        check(&TS, &[at(0, 0), at(72, 0), at(0, 0)]),
        Err(Error::Misaligned {
            tensor: 1,
            offset: 72,
            align: 16
        })
    );
}

#[test]
fn placement_count_is_checked() {
    assert_eq!(
        check(&TS, &[at(0, 0)]),
        Err(Error::PlacementLength {
            expected: 3,
            actual: 1
        })
    );
}
