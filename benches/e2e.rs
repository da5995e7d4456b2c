//! End to end, one frame after another with the history carried:
//!
//! * `tiny/float`: the f32 reference network (`float::Sequence`);
//! * `tiny/int8`: the host simulation (the core engine over the blob and planned arena, the
//!   dispatch kernels), calibrated model;
//! * `paper/int8`: the paper preset's INT8 engine (an uncalibrated model: same graph, plan and
//!   kernels as a calibrated one; the float network is too slow to calibrate here), few samples.
//!
//! Each INT8 bench runs at 1 thread (`int8/threads=1`, the ECU's single-threaded engine) and
//! at every core (`int8/threads=N`, `available_parallelism`; the engine's workers,
//! `quadbev_core::exec::threads`), one after the other on the same model and frames.
//!
//! Throughput is in multiply-accumulates (conv, linear, BEV pool), so criterion's `Gelem/s`
//! reads as GMAC/s. Run: `cargo bench --bench e2e` (`-- tiny` for the small preset only,
//! `-- threads=1` for the single-threaded runs only).

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, Recipe};
use quadbev_host::int8::sim::HostModel;

/// Thread counts of the INT8 benches: 1 and, when there is more than one core, all of them.
fn thread_counts() -> Vec<usize> {
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    if all > 1 {
        vec![1, all]
    } else {
        vec![1]
    }
}

/// Time of `iters` frames of `model` (engine time only, cycling over `frames`).
fn int8_frames(
    model: &HostModel,
    frames: &[quadbev_host::frames::FrameData],
    iters: u64,
) -> Duration {
    let seq: Vec<_> = (0..iters as usize)
        .map(|k| frames[k % frames.len()].clone())
        .collect();
    let mut total = 0.0;
    model
        .run(
            &seq,
            &|_| HeadMask::ALL,
            ExecPath::Dispatch,
            None,
            &mut |r| {
                total += r.seconds;
                Ok(())
            },
        )
        .expect("int8 run");
    Duration::from_secs_f64(total)
}

fn tiny(c: &mut Criterion) {
    let r = Recipe::builtin(NetConfig::tiny());
    let net = r.float_net().expect("tiny net");
    let built = r.build(&net).expect("tiny model");
    let model = HostModel::from_bytes(&built.blob).expect("load");
    let frames = scene_frames(1, 4, &net.rig).expect("frames");
    let macs = net.graph.macs_total(net.tables.kept_points() as u64);
    let mut g = c.benchmark_group("tiny");
    g.throughput(Throughput::Elements(macs));
    for t in thread_counts() {
        let mut m = model.clone();
        m.set_threads(t).expect("threads");
        g.bench_function(format!("int8/threads={t}"), |b| {
            b.iter_custom(|iters| int8_frames(&m, &frames, iters))
        });
    }
    let ex = Executor::new(&net.graph, &net.weights, &net.tables).expect("executor");
    g.bench_function("float", |b| {
        b.iter_custom(|iters| {
            let mut seq = Sequence::new();
            let t = std::time::Instant::now();
            for k in 0..iters as usize {
                let f = &frames[k % frames.len()];
                seq.step(&ex, f.images.clone(), f.pose)
                    .expect("float frame");
            }
            t.elapsed()
        })
    });
    g.finish();
}

fn paper(c: &mut Criterion) {
    let r = Recipe::builtin(NetConfig::paper());
    let net = r.float_net().expect("paper net");
    let built = uncalibrated_model(&net, &BuildOptions::default()).expect("paper model");
    let model = HostModel::from_bytes(&built.blob).expect("load");
    let frames = scene_frames(1, 1, &net.rig).expect("frames");
    let macs = net.graph.macs_total(net.tables.kept_points() as u64);
    let mut g = c.benchmark_group("paper");
    g.throughput(Throughput::Elements(macs));
    g.sample_size(10);
    g.warm_up_time(Duration::from_secs(1));
    g.measurement_time(Duration::from_secs(30));
    for t in thread_counts() {
        let mut m = model.clone();
        m.set_threads(t).expect("threads");
        g.bench_function(format!("int8/threads={t}"), |b| {
            b.iter_custom(|iters| int8_frames(&m, &frames, iters))
        });
    }
    g.finish();
}

criterion_group!(benches, tiny, paper);
criterion_main!(benches);
