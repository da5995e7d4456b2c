//! Softmax over the 118 depth bins of the paper preset: 6 cameras x 16 x 44 feature pixels,
//! channels-innermost (NHWC). Throughput element: one input value (one bin of one pixel).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::kernels::axis::AxisLayout;
use quadbev_core::kernels::portable;
use quadbev_core::kernels::softmax::{self, SoftmaxParams};
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let layout = AxisLayout::new(6 * 16 * 44, 118, 1);
    let input = common::data(layout.len().unwrap(), 2);
    let p = SoftmaxParams::from_scale(0.08, 1.0).unwrap();
    let mut out = vec![0i8; input.len()];
    let mut g = c.benchmark_group("softmax_118bins_6x16x44");
    g.throughput(Throughput::Elements(input.len() as u64));
    g.bench_function("reference", |b| {
        b.iter(|| softmax::softmax(black_box(&input), layout, &p, &mut out).unwrap())
    });
    g.bench_function("portable", |b| {
        b.iter(|| portable::softmax::softmax(black_box(&input), layout, &p, &mut out).unwrap())
    });
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch", |b| {
        b.iter(|| {
            quadbev_core::kernels::x86_64::softmax::softmax(black_box(&input), layout, &p, &mut out)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
