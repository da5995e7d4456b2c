//! Measures the planner on graph families: arena / lower bound for the greedy-by-size baseline
//! and for the chosen plan, and planning time.
//!
//! Run: `cargo run --release -p memory-plan --example plan_report`
//!
//! Families (all tensors 16-byte aligned, sizes in bytes of int8 activations):
//! * `chain+branches`: random DAG, each op reads 1-2 recent tensors, 30 % elementwise ops
//!   (same size, in place when they are their input's last reader);
//! * `wide fan-out`: random DAG whose ops read any earlier tensor (long lifetimes);
//! * `resnet basic`: ResNet-like chain, stages of residual blocks (conv, conv, add over the
//!   second conv's output, ReLU in place), each stage halving the spatial size and doubling
//!   channels, with a 1x1 projection on the skip at stage changes;
//! * `resnet bottlen.`: the same with ResNet-50 bottleneck blocks (1x1 reduce, 3x3, 1x1
//!   expand), where the in-place add decides the peak;
//! * `unet`: encoder-decoder with long skips (encoder features live until their decoder level);
//! * `6-camera`: a small backbone run on six cameras in turn, each camera's feature kept until
//!   a final merge, plus a persistent history tensor.
//!
//! A second table measures the schedule helper: the peak of live bytes and the planned arena
//! of a given order against the order `schedule::reorder` picks (for the cameras, the given
//! order runs the backbone layer by layer over all six cameras).

use memory_plan::schedule::{lifetimes, peak, reorder, schedule_scratch_len, Graph};
use memory_plan::{plan, scratch_len, verify, Options, Placement, Pool, Problem, Tensor};
use std::time::Instant;

/// xorshift64* (the planner's own search generator), deterministic.
type Rng = quadbev_rng::XorShift64Star;

/// One op of a graph: it reads `inputs` (earlier op indices) and writes one tensor of `size`.
struct Op {
    size: usize,
    inputs: Vec<usize>,
    elementwise: bool,
}

/// Graph to tensors: op `k` writes tensor `k` at step `k`; a tensor lives until its last
/// reader (graph outputs until the end). An elementwise op that is its input's last reader
/// (and has the same size) may write in place.
fn tensors_of(ops: &[Op], persistent: &[usize]) -> Vec<Tensor> {
    let n = ops.len();
    let mut last = vec![None::<usize>; n];
    for (k, op) in ops.iter().enumerate() {
        for &i in &op.inputs {
            last[i] = Some(last[i].map_or(k, |l: usize| l.max(k)));
        }
    }
    let mut ts: Vec<Tensor> = (0..n)
        .map(|k| Tensor::new(ops[k].size, 16, k as u32, last[k].unwrap_or(n) as u32))
        .collect();
    for &p in persistent {
        ts.push(Tensor::persistent(p, 16));
    }
    for (k, op) in ops.iter().enumerate() {
        // The op overwrites its first input (for an add: the branch, not the skip).
        if let Some(&i) = op.inputs.first() {
            if op.elementwise && last[i] == Some(k) && ops[i].size == op.size {
                ts[k].in_place_of = Some(i);
            }
        }
    }
    ts
}

fn random_dag(rng: &mut Rng, n: usize, window: usize) -> Vec<Op> {
    let mut ops: Vec<Op> = Vec::with_capacity(n);
    for k in 0..n {
        if k == 0 {
            ops.push(Op {
                size: 64 << rng.below(10),
                inputs: vec![],
                elementwise: false,
            });
            continue;
        }
        let pick = |rng: &mut Rng| k - 1 - rng.below(window.min(k));
        if rng.next_f64() <= 0.3 {
            let i = pick(rng);
            ops.push(Op {
                size: ops[i].size,
                inputs: vec![i],
                elementwise: true,
            });
        } else {
            let mut inputs = vec![pick(rng)];
            if rng.next_f64() <= 0.4 {
                let j = pick(rng);
                if j != inputs[0] {
                    inputs.push(j);
                }
            }
            ops.push(Op {
                size: (64 << rng.below(10)) + 16 * rng.below(64),
                inputs,
                elementwise: false,
            });
        }
    }
    ops
}

fn resnet(rng: &mut Rng, stages: usize, blocks: usize) -> Vec<Op> {
    let mut ops = Vec::new();
    let mut size = 64 * 64 * 32;
    ops.push(Op {
        size,
        inputs: vec![],
        elementwise: false,
    });
    for s in 0..stages {
        for b in 0..blocks + rng.below(2) {
            let x = ops.len() - 1;
            let down = s > 0 && b == 0;
            let out = if down { size / 2 } else { size };
            ops.push(Op {
                size: out,
                inputs: vec![x],
                elementwise: false,
            });
            ops.push(Op {
                size: out,
                inputs: vec![ops.len() - 1],
                elementwise: false,
            });
            let y = ops.len() - 1;
            let skip = if down {
                ops.push(Op {
                    size: out,
                    inputs: vec![x],
                    elementwise: false,
                });
                ops.len() - 1
            } else {
                x
            };
            // add(y, skip) written over y: modelled as elementwise on y, reading skip too.
            ops.push(Op {
                size: out,
                inputs: vec![y, skip],
                elementwise: true,
            });
            // ReLU in place.
            ops.push(Op {
                size: out,
                inputs: vec![ops.len() - 1],
                elementwise: true,
            });
            size = out;
        }
    }
    ops
}

/// ResNet-50-like bottleneck blocks: 1x1 reduce to a quarter, 3x3, 1x1 expand, add over the
/// expansion (in place), ReLU (in place); the first block of a stage halves the spatial size
/// with a projection on the skip.
fn bottleneck(rng: &mut Rng, stages: usize, blocks: usize) -> Vec<Op> {
    let mut ops = Vec::new();
    let mut size = 56 * 56 * 256;
    ops.push(Op {
        size,
        inputs: vec![],
        elementwise: false,
    });
    for s in 0..stages {
        for b in 0..blocks + rng.below(2) {
            let x = ops.len() - 1;
            let down = s > 0 && b == 0;
            let out = if down { size / 2 } else { size };
            for width in [out / 4, out / 4, out] {
                ops.push(Op {
                    size: width,
                    inputs: vec![ops.len() - 1],
                    elementwise: false,
                });
            }
            let y = ops.len() - 1;
            let skip = if down {
                ops.push(Op {
                    size: out,
                    inputs: vec![x],
                    elementwise: false,
                });
                ops.len() - 1
            } else {
                x
            };
            ops.push(Op {
                size: out,
                inputs: vec![y, skip],
                elementwise: true,
            });
            ops.push(Op {
                size: out,
                inputs: vec![ops.len() - 1],
                elementwise: true,
            });
            size = out;
        }
    }
    ops
}

fn unet(rng: &mut Rng, levels: usize) -> Vec<Op> {
    let mut ops = Vec::new();
    let mut size = 128 * 128 * 16;
    let mut skips = Vec::new();
    ops.push(Op {
        size,
        inputs: vec![],
        elementwise: false,
    });
    for _ in 0..levels {
        for _ in 0..1 + rng.below(2) {
            ops.push(Op {
                size,
                inputs: vec![ops.len() - 1],
                elementwise: false,
            });
        }
        skips.push(ops.len() - 1);
        size /= 2;
        ops.push(Op {
            size,
            inputs: vec![ops.len() - 1],
            elementwise: false,
        });
    }
    for &s in skips.iter().rev() {
        let up = ops[s].size;
        ops.push(Op {
            size: up,
            inputs: vec![ops.len() - 1],
            elementwise: false,
        });
        ops.push(Op {
            size: up,
            inputs: vec![ops.len() - 1, s],
            elementwise: false,
        });
    }
    ops
}

fn cameras(rng: &mut Rng, cams: usize) -> Vec<Op> {
    let mut ops = Vec::new();
    let mut feats = Vec::new();
    for _ in 0..cams {
        let mut size = 3 * 96 * 256;
        ops.push(Op {
            size,
            inputs: vec![],
            elementwise: false,
        });
        for _ in 0..4 + rng.below(3) {
            size = size * 2 / 3 + 16 * rng.below(32);
            ops.push(Op {
                size,
                inputs: vec![ops.len() - 1],
                elementwise: false,
            });
        }
        feats.push(ops.len() - 1);
    }
    let total: usize = feats.iter().map(|&f| ops[f].size).sum();
    ops.push(Op {
        size: total / 2,
        inputs: feats,
        elementwise: false,
    });
    ops
}

/// The cameras graph again, with the order that runs it layer by layer over all cameras.
fn cameras_layered(rng: &mut Rng, cams: usize) -> (Vec<Op>, Vec<usize>) {
    let ops = cameras(rng, cams);
    // Camera c's ops are the runs between inputs (ops without inputs); the merge is last.
    let mut runs: Vec<Vec<usize>> = Vec::new();
    for (k, op) in ops[..ops.len() - 1].iter().enumerate() {
        if op.inputs.is_empty() {
            runs.push(Vec::new());
        }
        if let Some(r) = runs.last_mut() {
            r.push(k);
        }
    }
    let depth = runs.iter().map(Vec::len).max().unwrap_or(0);
    let mut order: Vec<usize> = (0..depth)
        .flat_map(|l| runs.iter().filter_map(move |r| r.get(l).copied()))
        .collect();
    order.push(ops.len() - 1);
    (ops, order)
}

/// Planned arena (chosen strategy, 16-byte alignment, no in-place) of `ops` run in `order`.
fn arena_of(g: &Graph<'_>, order: &[usize], scratch: &mut [usize]) -> usize {
    let n = order.len();
    let mut ts = vec![Tensor::new(0, 16, 0, 0); n];
    lifetimes(g, order, 16, &mut ts, scratch).unwrap();
    let pools = [Pool {
        capacity: usize::MAX / 2,
    }];
    let problem = Problem {
        tensors: &ts,
        pools: &pools,
    };
    let mut out = vec![Placement::default(); n];
    let mut s = vec![0usize; scratch_len(n)];
    plan(&problem, &Options::default(), &mut out, &mut s)
        .unwrap()
        .arena_bytes
}

/// Mean peak and arena of the given orders and of the reordered ones, and the mean saving.
fn measure_schedule(family: &str, instances: Vec<(Vec<Op>, Vec<usize>)>) {
    let (mut p0, mut p1, mut a0, mut a1, mut save, mut us) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let count = instances.len() as f64;
    for (ops, given) in &instances {
        let sizes: Vec<usize> = ops.iter().map(|o| o.size).collect();
        let mut starts = vec![0];
        let mut inputs = vec![];
        for o in ops {
            inputs.extend(&o.inputs);
            starts.push(inputs.len());
        }
        let g = Graph {
            sizes: &sizes,
            starts: &starts,
            inputs: &inputs,
        };
        let mut scratch = vec![0usize; schedule_scratch_len(ops.len())];
        let base = peak(&g, given, &mut scratch).unwrap();
        let mut order = vec![0; ops.len()];
        let t0 = Instant::now();
        let new = reorder(&g, Some(given), &mut order, &mut scratch).unwrap();
        us += t0.elapsed().as_secs_f64() * 1e6;
        let (arena0, arena1) = (
            arena_of(&g, given, &mut scratch),
            arena_of(&g, &order, &mut scratch),
        );
        p0 += base as f64;
        p1 += new as f64;
        a0 += arena0 as f64;
        a1 += arena1 as f64;
        save += 100.0 * (1.0 - arena1 as f64 / arena0 as f64);
    }
    println!(
        "| {:<17} | {:>10.0} | {:>10.0} | {:>10.0} | {:>10.0} | {:>6.1} | {:>6.0} |",
        family,
        p0 / count,
        p1 / count,
        a0 / count,
        a1 / count,
        save / count,
        us / count
    );
}

struct Row {
    family: &'static str,
    tensors: usize,
    greedy_ratio: Vec<f64>,
    chosen_ratio: Vec<f64>,
    gain: Vec<f64>,
    optimal: usize,
    greedy_us: Vec<f64>,
    chosen_us: Vec<f64>,
    naive_ratio: Vec<f64>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

fn measure(family: &'static str, instances: Vec<Vec<Tensor>>) -> Row {
    let mut row = Row {
        family,
        tensors: 0,
        greedy_ratio: vec![],
        chosen_ratio: vec![],
        gain: vec![],
        optimal: 0,
        greedy_us: vec![],
        chosen_us: vec![],
        naive_ratio: vec![],
    };
    let pools = [Pool {
        capacity: usize::MAX / 2,
    }];
    for ts in &instances {
        row.tensors += ts.len();
        let problem = Problem {
            tensors: ts,
            pools: &pools,
        };
        let mut out = vec![Placement::default(); ts.len()];
        let mut scratch = vec![0usize; scratch_len(ts.len())];
        let t0 = Instant::now();
        let base = plan(&problem, &Options::baseline(), &mut out, &mut scratch).unwrap();
        row.greedy_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t0 = Instant::now();
        let chosen = plan(&problem, &Options::default(), &mut out, &mut scratch).unwrap();
        row.chosen_us.push(t0.elapsed().as_secs_f64() * 1e6);
        verify(&problem, &out).unwrap();
        let lb = chosen.lower_bound as f64;
        row.greedy_ratio.push(base.arena_bytes as f64 / lb);
        row.chosen_ratio.push(chosen.arena_bytes as f64 / lb);
        row.gain
            .push(100.0 * (1.0 - chosen.arena_bytes as f64 / base.arena_bytes as f64));
        row.naive_ratio.push(chosen.naive_bytes as f64 / lb);
        row.optimal += usize::from(chosen.arena_bytes == chosen.lower_bound);
    }
    row.tensors /= instances.len().max(1);
    row
}

fn main() {
    let mut rng = Rng::new(0x5EED_1234_ABCD_0001);
    let per = 20;
    let mut rows = Vec::new();
    for &n in &[30usize, 100, 300] {
        let inst = (0..per)
            .map(|_| tensors_of(&random_dag(&mut rng, n, 4), &[]))
            .collect();
        rows.push(measure("chain+branches", inst));
    }
    for &n in &[30usize, 100] {
        let inst = (0..per)
            .map(|_| tensors_of(&random_dag(&mut rng, n, n), &[]))
            .collect();
        rows.push(measure("wide fan-out", inst));
    }
    let inst = (0..per)
        .map(|_| tensors_of(&resnet(&mut rng, 4, 2), &[]))
        .collect();
    rows.push(measure("resnet basic", inst));
    let inst = (0..per)
        .map(|_| tensors_of(&bottleneck(&mut rng, 4, 3), &[]))
        .collect();
    rows.push(measure("resnet bottlen.", inst));
    let inst = (0..per)
        .map(|_| tensors_of(&unet(&mut rng, 4), &[]))
        .collect();
    rows.push(measure("unet", inst));
    let inst = (0..per)
        .map(|_| tensors_of(&cameras(&mut rng, 6), &[64 * 64 * 32]))
        .collect();
    rows.push(measure("6-camera", inst));

    println!("{per} instances per row; ratios are arena / lower bound (mean / max); gain is the");
    println!("arena saved by the chosen plan against greedy by size; time is per plan, in us.\n");
    println!(
        "| family          | tensors | naive/LB | greedy/LB     | chosen/LB     | gain %  | at LB | greedy us | chosen us |"
    );
    println!(
        "|-----------------|--------:|---------:|---------------|---------------|--------:|------:|----------:|----------:|"
    );
    for r in &rows {
        println!(
            "| {:<15} | {:>7} | {:>8.2} | {:.3} / {:.3} | {:.3} / {:.3} | {:>7.2} | {:>2}/{:<2} | {:>9.0} | {:>9.0} |",
            r.family,
            r.tensors,
            mean(&r.naive_ratio),
            mean(&r.greedy_ratio),
            max(&r.greedy_ratio),
            mean(&r.chosen_ratio),
            max(&r.chosen_ratio),
            mean(&r.gain),
            r.optimal,
            per,
            mean(&r.greedy_us),
            mean(&r.chosen_us),
        );
    }

    println!("\nSchedule helper ({per} instances per row, means; bytes; reorder time in us):\n");
    println!(
        "| family            | peak given | peak reord | arena given| arena reord| save % | us     |"
    );
    println!(
        "|-------------------|-----------:|-----------:|-----------:|-----------:|-------:|-------:|"
    );
    let inst = (0..per).map(|_| cameras_layered(&mut rng, 6)).collect();
    measure_schedule("6-camera layered", inst);
    for (name, n, window) in [("chain+branches", 100, 4), ("wide fan-out", 100, 100)] {
        let inst = (0..per)
            .map(|_| {
                let ops = random_dag(&mut rng, n, window);
                let order = (0..ops.len()).collect();
                (ops, order)
            })
            .collect();
        measure_schedule(name, inst);
    }
    let inst = (0..per)
        .map(|_| {
            let ops = unet(&mut rng, 4);
            let order = (0..ops.len()).collect();
            (ops, order)
        })
        .collect();
    measure_schedule("unet", inst);
}
