//! Bilinear upsampling x2 (FPN_LSS style): 64 channels, 64 x 64 -> 128 x 128, both
//! align_corners settings. Throughput element: one output value = 4 multiply-accumulates
//! (GMAC/s-equivalent = 4 x Gelem/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::kernels::upsample;
use quadbev_core::kernels::{portable, Nhwc};
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let shape = Nhwc::new(1, 64, 64, 64);
    let input = common::data(shape.len().unwrap(), 5);
    let mut out = vec![0i8; shape.len().unwrap() * 4];
    let mut g = c.benchmark_group("upsample_bilinear_x2_64ch_64x64");
    g.throughput(Throughput::Elements(out.len() as u64));
    for ac in [false, true] {
        g.bench_function(format!("reference/align_corners={ac}"), |b| {
            b.iter(|| {
                upsample::upsample_bilinear(black_box(&input), shape, 2, 2, ac, &mut out).unwrap()
            })
        });
        g.bench_function(format!("portable/align_corners={ac}"), |b| {
            b.iter(|| {
                portable::upsample::upsample_bilinear(black_box(&input), shape, 2, 2, ac, &mut out)
                    .unwrap()
            })
        });
    }
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch/align_corners=false", |b| {
        b.iter(|| {
            quadbev_core::kernels::x86_64::upsample::upsample_bilinear(
                black_box(&input),
                shape,
                2,
                2,
                false,
                &mut out,
            )
            .unwrap()
        })
    });
    g.bench_function("nearest", |b| {
        b.iter(|| upsample::upsample_nearest(black_box(&input), shape, 2, 2, &mut out).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
