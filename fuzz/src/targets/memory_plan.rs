//! The memory planner on arbitrary problems. A plan that succeeds must pass the verifier and
//! use at least the lower bound in each pool; the verifier must also survive arbitrary
//! placements of the same problem.

use memory_plan::{
    lower_bound, plan, scratch_len, verify, Options, Placement, Pool, Problem, Tensor,
};

use super::Outcome;
use crate::bytes::Reader;

/// Most tensors of a case.
pub const MAX_TENSORS: usize = 48;

/// The problem, options and placements `data` describes.
pub fn decode(data: &[u8]) -> (Vec<Tensor>, Vec<Pool>, Options, Vec<Placement>) {
    let mut r = Reader::new(data);
    let pools: Vec<Pool> = (0..r.in_range(1, memory_plan::MAX_POOLS + 1))
        .map(|_| Pool {
            capacity: match r.u8() {
                0 => usize::MAX,
                1 => 0,
                b => usize::from(b) << r.in_range(0, 16),
            },
        })
        .collect();
    let n = r.in_range(0, MAX_TENSORS);
    let mut tensors = Vec::with_capacity(n);
    for i in 0..n {
        let size = match r.u8() {
            0 => 0,
            255 => usize::MAX - usize::from(r.u8()),
            b => usize::from(b) << r.in_range(0, 12),
        };
        let align = 1usize << r.in_range(0, 7);
        let first = u32::from(r.u8() % 64);
        let last = first.saturating_add(u32::from(r.u8() % 16));
        let flags = r.u8();
        tensors.push(Tensor {
            size,
            align: if flags & 0x80 != 0 { 3 } else { align },
            first,
            last: if flags & 0x40 != 0 {
                first.saturating_sub(1)
            } else {
                last
            },
            persistent: flags & 1 != 0,
            pool: usize::from(flags >> 1 & 3),
            weight: u32::from(r.u8()),
            in_place_of: (flags & 8 != 0).then(|| r.in_range(0, n) % (i + 2)),
        });
    }
    let options = Options {
        baseline_only: r.u8() & 1 != 0,
        in_place: r.u8() & 1 != 0,
        search_evaluations: u32::from(r.u8()),
        exact_limit: r.in_range(0, 9),
        exact_budget: u64::from(r.u16()) * 4,
    };
    let placements = (0..n)
        .map(|_| Placement {
            offset: usize::from(r.u16()) << r.in_range(0, 4),
            pool: usize::from(r.u8() % 5),
        })
        .collect();
    (tensors, pools, options, placements)
}

/// The bytes of a valid case for [`decode`]: one unbounded pool, `n` transient tensors with
/// overlapping lifetimes, the default planner options (a seed generator).
pub fn encode_valid(seed: u64, n: usize) -> Vec<u8> {
    let mut rng = quadbev_rng::SplitMix64::new(seed);
    let mut v = Vec::new();
    let word = |v: &mut Vec<u8>, x: u32| v.extend_from_slice(&x.to_le_bytes());
    word(&mut v, 0); // one pool
    v.push(0); // capacity: unbounded
    word(&mut v, n.min(MAX_TENSORS) as u32);
    for i in 0..n.min(MAX_TENSORS) {
        v.push(1 + (rng.next_u64() % 250) as u8); // size
        word(&mut v, (rng.next_u64() % 6) as u32); // size shift
        word(&mut v, (rng.next_u64() % 5) as u32); // align = 1 << this
        v.push((i % 60) as u8); // first step
        v.push((rng.next_u64() % 6) as u8); // lifetime
        v.push(u8::from(rng.next_u64().is_multiple_of(8))); // flags: sometimes persistent
        v.push(rng.next_u64() as u8); // weight
    }
    v.extend_from_slice(&[0, 1, 200]); // options: search on, in place, 200 evaluations
    word(&mut v, 6); // exact limit
    v.extend_from_slice(&5000u16.to_le_bytes()); // exact budget / 4
    v
}

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    let (tensors, pools, options, arbitrary) = decode(data);
    let problem = Problem {
        tensors: &tensors,
        pools: &pools,
    };
    let _ = verify(&problem, &arbitrary);
    let mut out = vec![Placement::default(); tensors.len()];
    let mut scratch = vec![0usize; scratch_len(tensors.len())];
    match plan(&problem, &options, &mut out, &mut scratch) {
        Ok(report) => {
            if let Err(e) = verify(&problem, &out) {
                panic!("the planner's placements fail the verifier: {e:?}");
            }
            assert!(
                report.arena_bytes >= report.lower_bound,
                "plan below its own lower bound: {report:?}"
            );
            if pools.len() == 1 {
                if let Ok(bound) = lower_bound(&problem) {
                    assert!(
                        report.arena_bytes >= bound,
                        "plan below the lower bound {bound}"
                    );
                }
            }
            Outcome::Accepted
        }
        Err(_) => Outcome::Rejected,
    }
}
