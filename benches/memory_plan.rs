//! Planning and verification time of `memory-plan` on a random DAG and a ResNet-50-like chain;
//! verification also on a 1,500-tensor random DAG (the size of a large model), both with the
//! `O(n^2)` reference `verify` and the `O(n log n)` sweep `verify_with_scratch`.
//!
//! Run: `cargo bench --bench memory_plan -- --warm-up-time 1 --measurement-time 3`
//! (verification only: `cargo bench --bench memory_plan -- verify`)

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use memory_plan::{
    plan, scratch_len, verify, verify_scratch_len, verify_with_scratch, Options, Placement, Pool,
    Problem, Tensor,
};
use std::hint::black_box;

/// A random DAG of `n` ops (each reads one or two of the last four tensors, 30 % elementwise
/// in place), from a fixed xorshift64* seed.
fn random_dag(n: usize) -> Vec<Tensor> {
    let mut r = quadbev_rng::XorShift64Star::new(0x1234_5678_9ABC_DEF1);
    let mut rnd = |m: usize| r.below(m);
    let mut sizes = vec![];
    let mut inputs: Vec<Vec<usize>> = vec![];
    let mut elementwise = vec![];
    for k in 0..n {
        let ew = k > 0 && rnd(10) < 3;
        let mut ins = vec![];
        if k > 0 {
            ins.push(k - 1 - rnd(4.min(k)));
            if !ew && rnd(10) < 4 {
                let j = k - 1 - rnd(4.min(k));
                if j != ins[0] {
                    ins.push(j);
                }
            }
        }
        sizes.push(if ew {
            sizes[ins[0]]
        } else {
            (64 << rnd(10)) + 16 * rnd(64)
        });
        inputs.push(ins);
        elementwise.push(ew);
    }
    chain_tensors(&sizes, &inputs, &elementwise)
}

/// ResNet-50-like bottleneck stages (1x1, 3x3, 1x1, add in place, ReLU in place).
fn bottleneck() -> Vec<Tensor> {
    let (mut sizes, mut inputs, mut ew) = (vec![56 * 56 * 256], vec![vec![]], vec![false]);
    let mut size = 56 * 56 * 256;
    for (s, blocks) in [3usize, 4, 6, 3].into_iter().enumerate() {
        for b in 0..blocks {
            let x = sizes.len() - 1;
            let out = if s > 0 && b == 0 { size / 2 } else { size };
            for w in [out / 4, out / 4, out] {
                inputs.push(vec![sizes.len() - 1]);
                sizes.push(w);
                ew.push(false);
            }
            let y = sizes.len() - 1;
            let skip = if out != size {
                inputs.push(vec![x]);
                sizes.push(out);
                ew.push(false);
                sizes.len() - 1
            } else {
                x
            };
            inputs.push(vec![y, skip]);
            sizes.push(out);
            ew.push(true);
            inputs.push(vec![sizes.len() - 1]);
            sizes.push(out);
            ew.push(true);
            size = out;
        }
    }
    chain_tensors(&sizes, &inputs, &ew)
}

/// Op k writes tensor k at step k; lifetimes end at the last reader; an elementwise op that is
/// its first input's last reader writes over it.
fn chain_tensors(sizes: &[usize], inputs: &[Vec<usize>], ew: &[bool]) -> Vec<Tensor> {
    let n = sizes.len();
    let mut last: Vec<usize> = (0..n).map(|_| n).collect();
    let mut read = vec![false; n];
    for (k, ins) in inputs.iter().enumerate() {
        for &i in ins {
            last[i] = if read[i] { last[i].max(k) } else { k };
            read[i] = true;
        }
    }
    let mut ts: Vec<Tensor> = (0..n)
        .map(|k| Tensor::new(sizes[k], 16, k as u32, last[k] as u32))
        .collect();
    for k in 0..n {
        if let Some(&i) = inputs[k].first() {
            if ew[k] && last[i] == k && sizes[i] == sizes[k] {
                ts[k].in_place_of = Some(i);
            }
        }
    }
    ts
}

fn bench(c: &mut Criterion) {
    let pools = [Pool {
        capacity: usize::MAX / 2,
    }];
    let mut group = c.benchmark_group("memory_plan");
    for (name, ts) in [
        ("dag100", random_dag(100)),
        ("dag300", random_dag(300)),
        ("resnet50", bottleneck()),
    ] {
        let problem = Problem {
            tensors: &ts,
            pools: &pools,
        };
        let mut out = vec![Placement::default(); ts.len()];
        let mut scratch = vec![0usize; scratch_len(ts.len())];
        for (label, options) in [
            ("greedy", Options::baseline()),
            ("chosen", Options::default()),
        ] {
            group.bench_with_input(BenchmarkId::new(label, name), &options, |b, o| {
                b.iter(|| plan(black_box(&problem), o, &mut out, &mut scratch).unwrap())
            });
        }
        plan(&problem, &Options::default(), &mut out, &mut scratch).unwrap();
        bench_verify(&mut group, name, &problem, &out);
    }
    // A large model: planned once with the greedy baseline (the default planner's search is
    // slow at this size and verification does not depend on the plan's quality).
    let ts = random_dag(1500);
    let problem = Problem {
        tensors: &ts,
        pools: &pools,
    };
    let mut out = vec![Placement::default(); ts.len()];
    let mut scratch = vec![0usize; scratch_len(ts.len())];
    plan(&problem, &Options::baseline(), &mut out, &mut scratch).unwrap();
    bench_verify(&mut group, "dag1500", &problem, &out);
    group.finish();
}

/// `verify` (the `O(n^2)` reference) and `verify_with_scratch` (the sweep) on one valid plan.
fn bench_verify(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    problem: &Problem<'_>,
    out: &[Placement],
) {
    group.bench_function(BenchmarkId::new("verify", name), |b| {
        b.iter(|| verify(black_box(problem), black_box(out)).unwrap())
    });
    let mut scratch = vec![0usize; verify_scratch_len(problem.tensors.len())];
    group.bench_function(BenchmarkId::new("verify_with_scratch", name), |b| {
        b.iter(|| verify_with_scratch(black_box(problem), black_box(out), &mut scratch).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
