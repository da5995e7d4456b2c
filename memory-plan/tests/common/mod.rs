//! Shared helpers: random problem generation and a planning wrapper.
#![allow(dead_code)]

use memory_plan::{plan, scratch_len, Options, Placement, PlanReport, Pool, Problem, Tensor};
use proptest::prelude::*;

/// Raw random material for one tensor; `build` turns a list of these into a valid problem.
#[derive(Debug, Clone)]
pub struct RawTensor {
    pub size: usize,
    pub align_log2: u32,
    pub first: u32,
    pub len: u32,
    pub persistent: bool,
    pub pool: usize,
    pub weight: u32,
    /// Try to declare this tensor in place of an earlier one (picked by this number).
    pub in_place: Option<usize>,
}

/// Random tensors: `max_tensors` at most, sizes up to `max_size`, steps below `steps`.
pub fn raw_tensors(
    max_tensors: usize,
    max_size: usize,
    steps: u32,
) -> impl Strategy<Value = Vec<RawTensor>> {
    let one = (
        0..=max_size,
        0u32..4,
        0..steps,
        0u32..4,
        prop::bool::weighted(0.08),
        0usize..2,
        0u32..100,
        prop::option::weighted(0.3, 0usize..64),
    )
        .prop_map(
            |(size, align_log2, first, len, persistent, pool, weight, in_place)| RawTensor {
                size,
                align_log2,
                first,
                len,
                persistent,
                pool,
                weight,
                in_place,
            },
        );
    prop::collection::vec(one, 1..=max_tensors)
}

/// Turns raw material into tensors that pass `Problem::validate` (with `pools` pools): an
/// in-place wish becomes a declaration over an earlier tensor whose last step is this tensor's
/// first, when one is free, and the output takes the input's size.
pub fn build(raw: &[RawTensor], pools: usize) -> Vec<Tensor> {
    let mut out: Vec<Tensor> = Vec::with_capacity(raw.len());
    let mut claimed = vec![false; raw.len()];
    for r in raw {
        let mut t = Tensor::new(r.size, 1 << r.align_log2, r.first, r.first + r.len)
            .in_pool(r.pool % pools)
            .with_weight(r.weight);
        if r.persistent {
            t.persistent = true;
        } else if let Some(pick) = r.in_place {
            let options: Vec<usize> = (0..out.len())
                .filter(|&i| {
                    let s = &out[i];
                    {
                        let chain_at_one_step = s.in_place_of.is_some() && s.first == s.last;
                        !(claimed[i] || s.persistent || chain_at_one_step)
                    }
                })
                .collect();
            if !options.is_empty() {
                let i = options[pick % options.len()];
                claimed[i] = true;
                t.size = out[i].size;
                t.first = out[i].last;
                t.last = t.first + r.len;
                t.in_place_of = Some(i);
            }
        }
        out.push(t);
    }
    out
}

/// Plans with `options`, returning the placements and the report.
pub fn run(
    tensors: &[Tensor],
    pools: &[Pool],
    options: &Options,
) -> memory_plan::Result<(Vec<Placement>, PlanReport)> {
    let problem = Problem { tensors, pools };
    let mut out = vec![Placement::default(); tensors.len()];
    let mut scratch = vec![0usize; scratch_len(tensors.len())];
    let report = plan(&problem, options, &mut out, &mut scratch)?;
    Ok((out, report))
}

/// One pool large enough for anything the generators make.
pub const BIG: [Pool; 1] = [Pool {
    capacity: usize::MAX / 2,
}];
