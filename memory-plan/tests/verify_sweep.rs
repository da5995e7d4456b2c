//! `verify_with_scratch` (the `O(n log n)` sweep) returns exactly the `Result` of `verify` (the
//! `O(n^2)` reference) on random problems with random, mostly invalid, placements and on
//! planned placements with a few tensors moved; plus hand-worked cases.

mod common;

use common::{build, run, RawTensor, BIG};
use memory_plan::{
    verify, verify_scratch_len, verify_with_scratch, Error, InPlaceRule, Options, Placement, Pool,
    Problem, Tensor,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::cell::Cell;

/// Cases of each random property.
const CASES: u32 = 6_000;

fn runner(cases: u32, seed: u8) -> TestRunner {
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(
        config,
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

/// Both functions on one plan, the sweep with garbage scratch of the exact and of a longer
/// length; asserts they agree and returns the reference's result.
fn same(tensors: &[Tensor], pools: &[Pool], out: &[Placement]) -> Result<(), Error> {
    let problem = Problem { tensors, pools };
    let reference = verify(&problem, out);
    let len = verify_scratch_len(tensors.len());
    for extra in [0, 3] {
        let mut scratch = vec![0xA5A5_A5A5usize; len + extra];
        let fast = verify_with_scratch(&problem, out, &mut scratch);
        assert_eq!(
            fast, reference,
            "tensors {tensors:?} pools {pools:?} out {out:?}"
        );
    }
    reference
}

/// Raw tensors with up to three preferred pools, many zero sizes and short lifetimes.
fn raw(max_tensors: usize, steps: u32) -> impl Strategy<Value = Vec<RawTensor>> {
    let one = (
        prop_oneof![1 => Just(0usize), 4 => 1usize..=24],
        0u32..4,
        0..steps,
        0u32..4,
        prop::bool::weighted(0.1),
        0usize..3,
        prop::option::weighted(0.4, 0usize..64),
    )
        .prop_map(
            |(size, align_log2, first, len, persistent, pool, in_place)| RawTensor {
                size,
                align_log2,
                first,
                len,
                persistent,
                pool,
                weight: 0,
                in_place,
            },
        );
    prop::collection::vec(one, 1..=max_tensors)
}

/// How one tensor is placed: `(pool step, slot, copy from, fault)`.
type RawPlace = (usize, usize, Option<usize>, u16);

fn raw_places(n: usize) -> impl Strategy<Value = Vec<RawPlace>> {
    prop::collection::vec(
        (
            0usize..3,
            0usize..10,
            prop::option::weighted(0.25, 0usize..64),
            0u16..1000,
        ),
        n,
    )
}

/// Placements from raw material: a slot of 8 bytes rounded up to the alignment in the preferred
/// pool or a slower one, often the input's placement for an in-place output, sometimes another
/// tensor's placement, rarely a wrong pool or a misaligned offset.
fn place(tensors: &[Tensor], pools: usize, raw: &[RawPlace]) -> Vec<Placement> {
    let mut out = vec![Placement::default(); tensors.len()];
    for (i, (t, &(step, slot, copy, fault))) in tensors.iter().zip(raw).enumerate() {
        let offset = (slot * 8).div_ceil(t.align) * t.align;
        let mut p = Placement {
            offset,
            pool: (t.pool + step).min(pools - 1),
        };
        if let Some(input) = t.in_place_of.filter(|_| fault < 600) {
            if input < i {
                p = out[input];
            }
        }
        if let Some(j) = copy.map(|c| c % tensors.len()).filter(|&j| j < i) {
            p = out[j];
        }
        match fault {
            0 => p.pool = pools,
            1 => p.offset += 1,
            2 => p.pool = t.pool.saturating_sub(1),
            _ => {}
        }
        out[i] = p;
    }
    out
}

fn bump(count: &Cell<usize>) {
    count.set(count.get() + 1);
}

fn pools_of(caps: &[usize]) -> Vec<Pool> {
    caps.iter().map(|&capacity| Pool { capacity }).collect()
}

#[test]
fn random_placements_match_the_reference() {
    let strategy = (
        raw(40, 24),
        prop::collection::vec(96usize..200, 1..=3),
        1u32..24,
        prop::option::weighted(0.1, (0usize..64, 0usize..64)),
    )
        .prop_flat_map(|(raw, caps, steps, corrupt)| {
            let n = raw.len();
            (
                Just(raw),
                Just(caps),
                Just(steps),
                Just(corrupt),
                raw_places(n),
            )
        });
    let kinds: [Cell<usize>; 3] = Default::default();
    runner(CASES, 21)
        .run(&strategy, |(mut raw, caps, steps, corrupt, places)| {
            // Compress lifetimes into `steps` steps: fewer steps, more conflicts.
            for r in raw.iter_mut() {
                r.first %= steps;
            }
            let pools = pools_of(&caps);
            let mut tensors = build(&raw, pools.len());
            // Sometimes a declaration the rules may reject: a second claim of a claimed input
            // (otherwise well-formed), or any index (a wrong size or step, itself, out of
            // range).
            let n = tensors.len();
            if let Some((t, input)) = corrupt {
                let t = t % n;
                let claimed = (0..n).filter_map(|j| tensors[j].in_place_of).nth(input);
                match claimed.filter(|_| input % 2 == 0) {
                    Some(i) if i != t => {
                        let src = tensors[i];
                        let out = &mut tensors[t];
                        out.size = src.size;
                        out.persistent = false;
                        out.first = src.last;
                        out.last = out.last.max(out.first);
                        out.in_place_of = Some(i);
                    }
                    _ => tensors[t].in_place_of = Some(input % (n + 1)),
                }
            }
            let out = place(&tensors, pools.len(), &places);
            match same(&tensors, &pools, &out) {
                Ok(()) => bump(&kinds[0]),
                Err(Error::Overlap { .. }) => bump(&kinds[1]),
                Err(_) => bump(&kinds[2]),
            }
            Ok(())
        })
        .unwrap();
    // The generator reaches every outcome often.
    let kinds = kinds.map(Cell::into_inner);
    assert!(kinds.iter().all(|&k| k > CASES as usize / 20), "{kinds:?}");
}

#[test]
fn planned_then_moved_placements_match_the_reference() {
    let strategy = (
        raw(40, 30),
        prop::bool::ANY,
        prop::collection::vec((0usize..64, 0usize..64, 0u8..4), 0..4),
    );
    let kinds: [Cell<usize>; 2] = Default::default();
    runner(CASES, 22)
        .run(&strategy, |(raw, two_pools, moves)| {
            let two = [
                Pool { capacity: 256 },
                Pool {
                    capacity: usize::MAX / 2,
                },
            ];
            let pools: &[Pool] = if two_pools { &two } else { &BIG };
            let tensors = build(&raw, pools.len());
            let Ok((mut out, _)) = run(&tensors, pools, &Options::default()) else {
                return Ok(());
            };
            assert_eq!(same(&tensors, pools, &out), Ok(()));
            let n = tensors.len();
            for (a, b, how) in moves {
                let (a, b) = (a % n, b % n);
                match how {
                    // Onto another tensor's placement (when the pool is allowed).
                    0 | 1 if out[b].pool >= tensors[a].pool => out[a] = out[b],
                    // Down by one alignment step.
                    2 => out[a].offset = out[a].offset.saturating_sub(tensors[a].align),
                    // Up by one alignment step.
                    _ => out[a].offset += tensors[a].align,
                }
            }
            match same(&tensors, pools, &out) {
                Ok(()) => bump(&kinds[0]),
                Err(_) => bump(&kinds[1]),
            }
            Ok(())
        })
        .unwrap();
    let kinds = kinds.map(Cell::into_inner);
    assert!(kinds.iter().all(|&k| k > CASES as usize / 20), "{kinds:?}");
}

/// Larger problems: 60 to 300 tensors over many steps, planned then moved.
#[test]
fn larger_planned_problems_match_the_reference() {
    let strategy = (
        raw(300, 200),
        prop::collection::vec((0usize..300, 0usize..300), 0..3),
    );
    runner(200, 23)
        .run(&strategy, |(raw, moves)| {
            let tensors = build(&raw, 1);
            let baseline = Options::baseline();
            let (mut out, _) = run(&tensors, &BIG, &baseline).unwrap();
            assert_eq!(same(&tensors, &BIG, &out), Ok(()));
            let n = tensors.len();
            for (a, b) in moves {
                out[a % n] = out[b % n];
            }
            same(&tensors, &BIG, &out).ok();
            Ok(())
        })
        .unwrap();
}

fn at(offset: usize, pool: usize) -> Placement {
    Placement { offset, pool }
}

const ONE: [Pool; 1] = [Pool { capacity: 1 << 20 }];

#[test]
fn in_place_chain_shares_one_offset() {
    // a -> b -> c, each overwriting the previous; all at offset 0.
    let mut ts = vec![
        Tensor::new(32, 4, 0, 1),
        Tensor::new(32, 4, 1, 2).overwriting(0),
        Tensor::new(32, 4, 2, 3).overwriting(1),
    ];
    assert_eq!(same(&ts, &ONE, &[at(0, 0); 3]), Ok(()));
    // d, live at step 1 on the same bytes, is nobody's partner: (0, 1) is exempt, (0, 2) never
    // meet, so the lowest pair is (0, 3).
    ts.push(Tensor::new(32, 4, 1, 1));
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0); 4]),
        Err(Error::Overlap { a: 0, b: 3 })
    );
    // d one word in: still overlaps a and b.
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(0, 0), at(0, 0), at(4, 0)]),
        Err(Error::Overlap { a: 0, b: 3 })
    );
    // Elsewhere d is fine.
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(0, 0), at(0, 0), at(32, 0)]),
        Ok(())
    );
}

#[test]
fn identical_pair_then_a_third_partner_of_only_one() {
    // b overwrites a at step 1; e, live at step 1, identical to both, overwrites nobody; the
    // sweep meets e last (it enters at step 1 after a and b).
    let ts = [
        Tensor::new(16, 4, 0, 1),
        Tensor::new(16, 4, 1, 2).overwriting(0),
        Tensor::new(16, 4, 1, 1),
    ];
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0); 3]),
        Err(Error::Overlap { a: 0, b: 2 })
    );
    // The in-place pair shifted by one word overlaps without the exemption.
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(4, 0), at(64, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
}

#[test]
fn reuse_over_time_is_fine_and_one_clash_is_found() {
    // 2,000 tensors on the same bytes, one step each: a long reuse chain.
    let n = 2_000u32;
    let mut ts: Vec<Tensor> = (0..n).map(|s| Tensor::new(64, 16, s, s)).collect();
    let mut out = vec![at(0, 0); ts.len()];
    assert_eq!(same(&ts, &ONE, &out), Ok(()));
    // One more tensor at step 1,234 on bytes 32..96 clashes with tensor 1,234 only.
    ts.push(Tensor::new(64, 16, 1_234, 1_234));
    out.push(at(32, 0));
    assert_eq!(
        same(&ts, &ONE, &out),
        Err(Error::Overlap { a: 1_234, b: 2_000 })
    );
    // A lifetime that touches the next step's tensor (last == first) clashes too.
    let ts = [Tensor::new(64, 16, 0, 3), Tensor::new(64, 16, 3, 5)];
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(0, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    let ts = [Tensor::new(64, 16, 0, 3), Tensor::new(64, 16, 4, 5)];
    assert_eq!(same(&ts, &ONE, &[at(0, 0), at(0, 0)]), Ok(()));
}

#[test]
fn nested_and_straddling_ranges_are_found() {
    // A big range live throughout, a small one inside it later.
    let ts = [Tensor::new(100, 1, 0, 9), Tensor::new(10, 1, 5, 5)];
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(10, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    // A range straddling two live ones, lower pair named.
    let ts = [
        Tensor::new(10, 1, 0, 9),
        Tensor::new(10, 1, 0, 9),
        Tensor::new(50, 1, 3, 3),
    ];
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(50, 0), at(5, 0)]),
        Err(Error::Overlap { a: 0, b: 2 })
    );
    // Between the two, touching both: fine.
    assert_eq!(same(&ts, &ONE, &[at(0, 0), at(60, 0), at(10, 0)]), Ok(()));
}

#[test]
fn persistent_zero_size_and_pools() {
    // A persistent tensor clashes with a transient one at any step.
    let ts = [Tensor::new(8, 1, 1_000, 1_000), Tensor::persistent(8, 1)];
    assert_eq!(
        same(&ts, &ONE, &[at(4, 0), at(0, 0)]),
        Err(Error::Overlap { a: 0, b: 1 })
    );
    // Zero-size tensors own no byte, even persistent or at the same offset.
    let ts = [
        Tensor::new(0, 1, 0, 9),
        Tensor::persistent(0, 1),
        Tensor::new(10, 1, 0, 9),
    ];
    assert_eq!(same(&ts, &ONE, &[at(5, 0), at(0, 0), at(0, 0)]), Ok(()));
    // Different pools never clash; a range in a lower pool is not a neighbour.
    let pools = [Pool { capacity: 256 }, Pool { capacity: 256 }];
    let ts = [
        Tensor::new(200, 1, 0, 9),
        Tensor::new(8, 1, 0, 9),
        Tensor::new(8, 1, 0, 9).in_pool(1),
    ];
    assert_eq!(
        same(&ts, &pools, &[at(0, 0), at(100, 1), at(100 + 8, 1)]),
        Ok(())
    );
    assert_eq!(
        same(&ts, &pools, &[at(0, 0), at(100, 1), at(104, 1)]),
        Err(Error::Overlap { a: 1, b: 2 })
    );
}

#[test]
fn errors_come_in_the_reference_order() {
    let ts = [Tensor::new(8, 8, 0, 1), Tensor::new(8, 8, 0, 1)];
    let problem = Problem {
        tensors: &ts,
        pools: &ONE,
    };
    let mut scratch = vec![0usize; verify_scratch_len(2)];
    // Too short a scratch is reported first, then the reference's errors in its order.
    assert_eq!(
        verify_with_scratch(&problem, &[at(0, 0)], &mut scratch[..7]),
        Err(Error::ScratchTooSmall {
            needed: 8,
            actual: 7
        })
    );
    assert_eq!(
        verify_with_scratch(&problem, &[at(0, 0)], &mut scratch),
        Err(Error::PlacementLength {
            expected: 2,
            actual: 1
        })
    );
    // Both in-place rules that look at other tensors, and their order.
    let claimed_twice = [
        Tensor::new(8, 1, 0, 1),
        Tensor::new(8, 1, 1, 2).overwriting(0),
        Tensor::new(8, 1, 1, 2).overwriting(0),
    ];
    assert_eq!(
        same(&claimed_twice, &ONE, &[at(0, 0); 3]),
        Err(Error::BadInPlace {
            tensor: 2,
            rule: InPlaceRule::InputClaimedTwice
        })
    );
    let mut both = claimed_twice;
    both[1].size = 4;
    assert_eq!(
        same(&both, &ONE, &[at(0, 0); 3]),
        Err(Error::BadInPlace {
            tensor: 1,
            rule: InPlaceRule::SizeDiffers
        })
    );
    // A per-tensor fault comes before an overlap.
    assert_eq!(
        same(&ts, &ONE, &[at(0, 0), at(3, 0)]),
        Err(Error::Misaligned {
            tensor: 1,
            offset: 3,
            align: 8
        })
    );
    // An invalid problem is reported first.
    let bad = [Tensor::new(8, 3, 0, 1)];
    assert_eq!(
        same(&bad, &ONE, &[at(0, 0)]),
        Err(Error::BadAlignment { tensor: 0 })
    );
    // No tensor at all.
    assert_eq!(same(&[], &ONE, &[]), Ok(()));
    assert_eq!(verify_scratch_len(0), 0);
    assert_eq!(verify_scratch_len(usize::MAX), usize::MAX);
}
