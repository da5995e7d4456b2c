//! The schedule helper: peaks of given orders, the reordering, and the tensors of an order.

mod common;

use common::{run, BIG};
use memory_plan::schedule::{lifetimes, peak, reorder, schedule_scratch_len, Graph};
use memory_plan::{lower_bound, verify, Error, Options, Problem, Tensor};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

/// Two cameras: input (100 bytes) -> conv (50 bytes) each, then a merge (10 bytes) of both.
/// Ops: 0 in0, 1 in1, 2 conv0, 3 conv1, 4 merge.
///
/// Layer by layer (0, 1, 2, 3, 4): live 100, 200, 250 (in0 in1 conv0), then in0 is freed:
/// 200 (in1 conv0 conv1), 110. Peak 250.
/// One camera at a time (0, 2, 1, 3, 4): 100, 150, 150 (conv0 in1), 200 (conv0 in1 conv1),
/// 110. Peak 200.
#[test]
fn streaming_cameras_lowers_the_peak() {
    let sizes = [100, 100, 50, 50, 10];
    let starts = [0, 0, 0, 1, 2, 4];
    let inputs = [0, 1, 2, 3];
    let g = Graph {
        sizes: &sizes,
        starts: &starts,
        inputs: &inputs,
    };
    let mut scratch = vec![0; schedule_scratch_len(5)];
    let layered = [0, 1, 2, 3, 4];
    assert_eq!(peak(&g, &layered, &mut scratch), Ok(250));
    assert_eq!(peak(&g, &[0, 2, 1, 3, 4], &mut scratch), Ok(200));
    let mut order = [0; 5];
    assert_eq!(
        reorder(&g, Some(&layered), &mut order, &mut scratch),
        Ok(200)
    );
    assert_eq!(order, [0, 2, 1, 3, 4]);

    // The tensors of that order: the planner meets the same peak.
    let mut ts = [Tensor::new(0, 1, 0, 0); 5];
    lifetimes(&g, &order, 1, &mut ts, &mut scratch).unwrap();
    assert_eq!(
        ts.iter().map(|t| (t.first, t.last)).collect::<Vec<_>>(),
        [(0, 1), (2, 3), (1, 4), (3, 4), (4, 4)]
    );
    let (_, report) = run(&ts, &BIG, &Options::default()).unwrap();
    assert_eq!(report.arena_bytes, 200);
}

#[test]
fn malformed_graphs_and_orders_are_errors() {
    let mut scratch = vec![0; schedule_scratch_len(3)];
    let mut order = [0; 3];
    // Op 2 reads op 5, which does not exist.
    let g = Graph {
        sizes: &[1, 1, 1],
        starts: &[0, 0, 1, 2],
        inputs: &[0, 5],
    };
    assert_eq!(
        reorder(&g, None, &mut order, &mut scratch),
        Err(Error::BadGraph { op: 2 })
    );
    // Bad starts.
    let g = Graph {
        sizes: &[1, 1, 1],
        starts: &[0, 1],
        inputs: &[0],
    };
    assert_eq!(
        peak(&g, &[0, 1, 2], &mut scratch),
        Err(Error::BadGraph { op: 3 })
    );
    // A cycle 1 -> 2 -> 1.
    let g = Graph {
        sizes: &[1, 1, 1],
        starts: &[0, 0, 1, 2],
        inputs: &[2, 1],
    };
    assert_eq!(
        reorder(&g, None, &mut order, &mut scratch),
        Err(Error::BadSchedule { step: 1 })
    );
    // An order with an op before its input, or repeated.
    let g = Graph {
        sizes: &[1, 1, 1],
        starts: &[0, 0, 1, 2],
        inputs: &[0, 1],
    };
    assert_eq!(
        peak(&g, &[1, 0, 2], &mut scratch),
        Err(Error::BadSchedule { step: 0 })
    );
    assert_eq!(
        peak(&g, &[0, 0, 1], &mut scratch),
        Err(Error::BadSchedule { step: 1 })
    );
    assert_eq!(
        peak(&g, &[0, 1, 2], &mut scratch[..2]),
        Err(Error::ScratchTooSmall {
            needed: 9,
            actual: 2
        })
    );
}

/// Random DAGs (each op reads up to three earlier ops): the reordering is a topological order,
/// never has a higher peak than the index order, and its peak is the lower bound of the
/// problem its lifetimes make.
#[test]
fn reorder_properties() {
    let graphs = prop::collection::vec(
        (
            1usize..200,
            prop::collection::vec(any::<prop::sample::Index>(), 0..3),
        ),
        1..40,
    );
    let config = Config {
        cases: 2000,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &[4; 32]));
    runner
        .run(&graphs, |ops| {
            let n = ops.len();
            let sizes: Vec<usize> = ops.iter().map(|o| o.0).collect();
            let mut starts = vec![0];
            let mut inputs = vec![];
            for (k, (_, ins)) in ops.iter().enumerate() {
                if k > 0 {
                    inputs.extend(ins.iter().map(|ix| ix.index(k)));
                }
                starts.push(inputs.len());
            }
            let g = Graph {
                sizes: &sizes,
                starts: &starts,
                inputs: &inputs,
            };
            let mut scratch = vec![0; schedule_scratch_len(n)];
            let index_order: Vec<usize> = (0..n).collect();
            let base = peak(&g, &index_order, &mut scratch).unwrap();
            let mut order = vec![0; n];
            let p = reorder(&g, Some(&index_order), &mut order, &mut scratch).unwrap();
            assert!(p <= base);
            assert_eq!(peak(&g, &order, &mut scratch), Ok(p));
            let mut ts = vec![Tensor::new(0, 1, 0, 0); n];
            lifetimes(&g, &order, 1, &mut ts, &mut scratch).unwrap();
            let problem = Problem {
                tensors: &ts,
                pools: &BIG,
            };
            assert_eq!(lower_bound(&problem), Ok(p));
            let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
            verify(&problem, &out).unwrap();
            assert!(report.arena_bytes >= p);
            Ok(())
        })
        .unwrap();
}
