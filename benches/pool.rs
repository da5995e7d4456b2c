//! Max pool 3x3, stride 1, padding 1: the detection decoder's peak test on a 128 x 128 heatmap
//! with 16 channels. Throughput element: one output value (a max over up to 9 inputs).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::kernels::pool::{self, PoolParams};
use quadbev_core::kernels::{portable, Nhwc};
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let shape = Nhwc::new(1, 128, 128, 16);
    let input = common::data(shape.len().unwrap(), 6);
    let p = PoolParams::PEAK_3X3;
    let mut out = vec![0i8; input.len()];
    let mut g = c.benchmark_group("max_pool_3x3_s1_p1_16ch_128x128");
    g.throughput(Throughput::Elements(out.len() as u64));
    g.bench_function("reference", |b| {
        b.iter(|| pool::max_pool(black_box(&input), shape, &p, &mut out).unwrap())
    });
    g.bench_function("portable", |b| {
        b.iter(|| portable::pool::max_pool(black_box(&input), shape, &p, &mut out).unwrap())
    });
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch", |b| {
        b.iter(|| {
            quadbev_core::kernels::x86_64::pool::max_pool(black_box(&input), shape, &p, &mut out)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
