//! Elementwise add with per-input requantization (a residual join of the BEV encoder):
//! 64 channels x 128 x 128. Throughput element: one output value.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::kernels::add::{self, AddParams};
use quadbev_core::kernels::{portable, Clamp};
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let len = 128 * 128 * 64;
    let a = common::data(len, 3);
    let b = common::data(len, 4);
    let p = AddParams::from_scales((0.05, -3), (0.07, 5), (0.09, -1), Clamp::NONE).unwrap();
    let mut out = vec![0i8; len];
    let mut g = c.benchmark_group("add_64ch_128x128");
    g.throughput(Throughput::Elements(len as u64));
    g.bench_function("reference", |bch| {
        bch.iter(|| add::add(black_box(&a), &b, &p, &mut out).unwrap())
    });
    g.bench_function("portable", |bch| {
        bch.iter(|| portable::add::add(black_box(&a), &b, &p, &mut out).unwrap())
    });
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch", |bch| {
        bch.iter(|| {
            quadbev_core::kernels::x86_64::add::add(black_box(&a), &b, &p, &mut out).unwrap()
        })
    });
    let mut inplace = a.clone();
    g.bench_function("portable_in_place", |bch| {
        bch.iter(|| portable::add::add_in_place(black_box(&mut inplace), &b, &p).unwrap())
    });
    // What the engine runs for an add over its input (`exec::op::add`): the table's in-place
    // kernel, over input 2 with the exchanged parameters.
    let table = quadbev_core::kernels::table::KernelTable::detect();
    let swapped = p.swapped();
    let mut over_b = b.clone();
    g.bench_function("table_in_place_over_2", |bch| {
        bch.iter(|| {
            table
                .add_in_place(black_box(&mut over_b), &a, &swapped)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
