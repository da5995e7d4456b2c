//! On small problems (up to 8 tensors, one pool) the planner's arena equals the optimum found by
//! an exhaustive search written here, independent of the planner's own search.
//!
//! # The brute force
//!
//! In any valid plan, every pair of tensors that are live at a common step and both occupy
//! bytes is in one of three relations: `a` entirely below `b` (`o_b >= o_a + s_a`), `b`
//! entirely below `a`, or (only for a declared in-place pair) the same offset. The search
//! enumerates every assignment of one relation to every such pair (3 choices for in-place
//! pairs, 2 for the others) and, for each, computes the *least* offsets that satisfy all chosen
//! relations and the alignments, by raising offsets from 0 until nothing changes.
//!
//! Why these offsets suffice: take any valid plan `X` and the relations it satisfies. Every
//! raise keeps the offsets at or below `X` (each raise moves an offset to the smallest aligned
//! value its relation allows, and `X`'s offset is such a value, so it is at least that large),
//! so the least solution ends no higher than `X`; and it satisfies every relation, so it is a
//! valid plan itself. Hence the minimum over all relation assignments of the least solution's
//! arena is the optimum over all plans: no offset outside these least solutions can do better.
//! Relations that form a cycle (`a` below `b` below `a`) have no solution; the raising then
//! climbs past the cut-off and the assignment is dropped. Partial assignments give a lower
//! arena than any completion (fewer relations, lower least solution), so cutting a branch whose
//! partial arena already reaches the best found is safe and the search stays exhaustive.

mod common;

use common::{build, raw_tensors, run, BIG};
use memory_plan::{verify, Options, Placement, Problem, Tensor};
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

#[derive(Clone, Copy, Debug)]
enum Rel {
    Below(usize, usize),
    Same(usize, usize),
}

fn round_up(v: usize, a: usize) -> usize {
    v.div_ceil(a) * a
}

/// Least aligned offsets satisfying `rels`, or `None` once some tensor would end past `cap`.
fn least(ts: &[Tensor], rels: &[Rel], cap: usize) -> Option<Vec<usize>> {
    let mut o = vec![0usize; ts.len()];
    loop {
        let mut changed = false;
        for &r in rels {
            match r {
                Rel::Below(lo, hi) => {
                    let need = round_up(o[lo] + ts[lo].size, ts[hi].align);
                    if o[hi] < need {
                        o[hi] = need;
                        changed = true;
                    }
                }
                Rel::Same(a, b) => {
                    let need = round_up(o[a].max(o[b]), ts[a].align.max(ts[b].align));
                    if o[a] != need || o[b] != need {
                        o[a] = need;
                        o[b] = need;
                        changed = true;
                    }
                }
            }
        }
        if (0..ts.len()).any(|t| o[t] + ts[t].size > cap) {
            return None;
        }
        if !changed {
            return Some(o);
        }
    }
}

fn arena(ts: &[Tensor], o: &[usize]) -> usize {
    ts.iter()
        .zip(o)
        .map(|(t, &o)| o + t.size)
        .max()
        .unwrap_or(0)
}

/// Smallest arena of any valid plan that ends at or below `cap` (None if there is none), with
/// the offsets of one plan achieving it.
fn brute_force(ts: &[Tensor], cap: usize) -> Option<(usize, Vec<usize>)> {
    let pairs: Vec<(usize, usize, bool)> = (0..ts.len())
        .flat_map(|a| (a + 1..ts.len()).map(move |b| (a, b)))
        .filter(|&(a, b)| ts[a].conflicts_with(&ts[b]))
        .map(|(a, b)| {
            let in_place = ts[a].in_place_of == Some(b) || ts[b].in_place_of == Some(a);
            (a, b, in_place)
        })
        .collect();
    let mut best: Option<(usize, Vec<usize>)> = None;
    let mut rels = Vec::new();
    fn go(
        ts: &[Tensor],
        pairs: &[(usize, usize, bool)],
        rels: &mut Vec<Rel>,
        cap: usize,
        best: &mut Option<(usize, Vec<usize>)>,
    ) {
        // Only strictly better plans are of interest once one is known.
        let limit = match best {
            Some((b, _)) => match b.checked_sub(1) {
                Some(l) => l,
                None => return,
            },
            None => cap,
        };
        let Some(o) = least(ts, rels, limit) else {
            return;
        };
        let Some((&(a, b, in_place), rest)) = pairs.split_first() else {
            *best = Some((arena(ts, &o), o));
            return;
        };
        let mut choices = vec![Rel::Below(a, b), Rel::Below(b, a)];
        if in_place {
            choices.push(Rel::Same(a, b));
        }
        for r in choices {
            rels.push(r);
            go(ts, rest, rels, cap, best);
            rels.pop();
            if best.as_ref().is_some_and(|(b, _)| *b == 0) {
                return;
            }
        }
    }
    go(ts, &pairs, &mut rels, cap, &mut best);
    best
}

fn check_against_brute_force(cases: u32, seed: u8) {
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = TestRunner::new_with_rng(
        config,
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    );
    // How many cases are not settled by the bound alone, and how many beat greedy: the test
    // must exercise both, or it proves little.
    let above_bound = std::cell::Cell::new(0u32);
    let beats_greedy = std::cell::Cell::new(0u32);
    runner
        .run(&raw_tensors(8, 12, 6), |raw| {
            let ts = build(&raw, 1);
            let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
            // Search everything up to the naive arena plus alignment slack, independent of the
            // planner's answer.
            let cap = ts.iter().map(|t| t.size + t.align).sum::<usize>();
            let (opt, offsets) = brute_force(&ts, cap).expect("stacking everything fits cap");
            let placements: Vec<Placement> = offsets
                .iter()
                .map(|&offset| Placement { offset, pool: 0 })
                .collect();
            let problem = Problem {
                tensors: &ts,
                pools: &BIG,
            };
            verify(&problem, &placements).expect("brute-force optimum is a valid plan");
            verify(&problem, &out).unwrap();
            assert_eq!(report.arena_bytes, opt, "planner vs brute force on {ts:?}");
            assert!(report.optimal);
            assert!(opt >= report.lower_bound);
            above_bound.set(above_bound.get() + u32::from(opt > report.lower_bound));
            beats_greedy.set(beats_greedy.get() + u32::from(opt < report.greedy_bytes));
            Ok(())
        })
        .unwrap();
    println!(
        "{cases} cases: optimum above the bound in {}, greedy not optimal in {}",
        above_bound.get(),
        beats_greedy.get()
    );
    assert!(above_bound.get() > cases / 100 && beats_greedy.get() > cases / 100);
}

#[test]
fn planner_matches_brute_force_on_small_problems() {
    check_against_brute_force(3000, 5);
}

#[test]
#[ignore = "long run, use --release -- --ignored"]
fn planner_matches_brute_force_long_run() {
    check_against_brute_force(30_000, 9);
}
