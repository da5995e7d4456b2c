//! Channel concatenation with requantized inputs, the tiny backbone's ELAN join at `paper`
//! width: 4 inputs of 32 channels over 6 cameras x 32 x 96, three of them requantized, one
//! copied. Throughput element: one output value.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::concat::{self, ConcatInput, ConcatRequant};
use quadbev_core::kernels::portable;
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let pixels = 6 * 32 * 96;
    let ch = 32;
    let data: Vec<Vec<i8>> = (0..4).map(|k| common::data(pixels * ch, 10 + k)).collect();
    let out_q = (0.05, -2);
    let q = [(0.04, 3), (0.05, -2), (0.09, 0), (0.02, -7)];
    let inputs: Vec<ConcatInput<'_>> = data
        .iter()
        .zip(q)
        .map(|(d, qi)| ConcatInput {
            data: d,
            axis_len: ch,
            requant: ConcatRequant::from_scales(qi, out_q).unwrap(),
        })
        .collect();
    let mut out = vec![0i8; pixels * 4 * ch];
    let mut g = c.benchmark_group("concat_4x32ch_6x32x96");
    g.throughput(Throughput::Elements(out.len() as u64));
    g.bench_function("reference", |b| {
        b.iter(|| {
            concat::concat_channels(black_box(&inputs), pixels, -2, Rounding::Double, &mut out)
                .unwrap()
        })
    });
    g.bench_function("portable", |b| {
        b.iter(|| {
            portable::concat::concat_channels(
                black_box(&inputs),
                pixels,
                -2,
                Rounding::Double,
                &mut out,
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
