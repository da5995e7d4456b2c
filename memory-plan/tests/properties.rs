//! Property tests over random problems: every plan verifies, never beats the lower bound, and is
//! never worse than the greedy-by-size baseline; reports are consistent; planning is
//! deterministic.

mod common;

use common::{build, raw_tensors, run, RawTensor, BIG};
use memory_plan::{lower_bound, verify, Error, Options, Pool, Problem, Tensor};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

/// Problems in the default run.
const DEFAULT_CASES: u32 = 10_000;
/// Problems in the ignored long run.
const LONG_CASES: u32 = 200_000;

/// Checks one problem; `multi` selects two pools of random capacity instead of one big pool.
fn check(raw: &[RawTensor], multi: Option<(usize, usize)>, check_determinism: bool) {
    let pools_multi;
    let pools: &[Pool] = match multi {
        Some((fast, slow)) => {
            pools_multi = [Pool { capacity: fast }, Pool { capacity: slow }];
            &pools_multi
        }
        None => &BIG,
    };
    let tensors: Vec<Tensor> = build(raw, pools.len());
    let problem = Problem {
        tensors: &tensors,
        pools,
    };
    problem.validate().expect("generator makes valid problems");

    let baseline = run(&tensors, pools, &Options::baseline());
    let chosen = run(&tensors, pools, &Options::default());
    let (base_out, base) = match (baseline, chosen.clone()) {
        (Ok(b), _) => b,
        (
            Err(Error::DoesNotFit {
                missing,
                needed,
                capacity,
                pool,
            }),
            Err(e),
        ) => {
            // The chosen plan can fail only where the baseline fails too.
            assert!(missing > 0 && needed == capacity + missing && pool == pools.len() - 1);
            match e {
                Error::DoesNotFit {
                    pool: p2,
                    missing: m2,
                    ..
                } => {
                    assert_eq!(p2, pool);
                    assert!(m2 <= missing, "chosen misses more bytes than the baseline");
                }
                other => panic!("unexpected error {other:?}"),
            }
            return;
        }
        (Err(Error::DoesNotFit { .. }), Ok(_)) => return,
        (Err(e), _) => panic!("baseline failed: {e:?}"),
    };
    verify(&problem, &base_out).expect("baseline plan verifies");
    let (out, report) = chosen.expect("chosen plan fits whenever the baseline does");
    verify(&problem, &out).expect("chosen plan verifies");

    assert!(report.arena_bytes >= report.lower_bound, "{report:?}");
    assert!(report.arena_bytes <= base.arena_bytes, "worse than greedy");
    assert_eq!(report.greedy_bytes, base.arena_bytes);
    assert_eq!(
        report.naive_bytes,
        tensors.iter().map(|t| t.size).sum::<usize>()
    );
    // Each pool's arena is the highest end of its tensors.
    for (p, usage) in report.pools().iter().enumerate() {
        let end = tensors
            .iter()
            .zip(&out)
            .filter(|(_, o)| o.pool == p)
            .map(|(t, o)| o.offset + t.size)
            .max()
            .unwrap_or(0);
        assert_eq!(usage.arena_bytes, end, "pool {p}");
        assert!(usage.arena_bytes >= usage.lower_bound);
        assert!(usage.arena_bytes <= usage.greedy_bytes);
        assert!(usage.arena_bytes <= pools[p].capacity);
    }
    if multi.is_none() {
        assert_eq!(report.lower_bound, lower_bound(&problem).unwrap());
    }
    if check_determinism {
        let (again, report2) = run(&tensors, pools, &Options::default()).unwrap();
        assert_eq!(again, out);
        assert_eq!(report2, report);
    }
}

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

fn problems() -> impl Strategy<Value = (Vec<RawTensor>, Option<(usize, usize)>, bool)> {
    (
        raw_tensors(14, 48, 12),
        prop::option::weighted(0.25, (0usize..160, 0usize..400)),
        prop::bool::weighted(0.05),
    )
}

fn run_properties(cases: u32, seed: u8) {
    runner(cases, seed)
        .run(&problems(), |(raw, multi, det)| {
            check(&raw, multi, det);
            Ok(())
        })
        .unwrap();
}

#[test]
fn random_problems_verify_and_beat_greedy() {
    run_properties(DEFAULT_CASES, 7);
}

#[test]
#[ignore = "long run, use --release -- --ignored"]
fn random_problems_long_run() {
    run_properties(LONG_CASES, 11);
}

/// Larger problems (up to 60 tensors) exercise the local search rather than the exact one.
#[test]
fn larger_random_problems() {
    runner(300, 3)
        .run(&raw_tensors(60, 256, 40), |raw| {
            check(&raw, None, true);
            Ok(())
        })
        .unwrap();
}
