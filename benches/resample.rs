//! Bilinear grid resample, the map head's BEV transform: 64 channels, 128 x 128 input, a
//! 200 x 200 grid (a slight rotation and zoom, align_corners = true, some samples outside).
//! Throughput element: one output value (pixel x channel) = 4 multiply-accumulates, so
//! GMAC/s-equivalent = 4 x Gelem/s.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::kernels::resample::{self, GridCoord, ResampleParams};
use quadbev_core::kernels::{portable, Nhwc};
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let shape = Nhwc::new(1, 128, 128, 64);
    let (oh, ow) = (200, 200);
    let input = common::data(shape.len().unwrap(), 1);
    let (sin, cos) = 0.1f64.sin_cos();
    let grid: Vec<[GridCoord; 2]> = (0..oh * ow)
        .map(|i| {
            let (y, x) = (
                (i / ow) as f64 / (oh - 1) as f64 * 2.0 - 1.0,
                (i % ow) as f64 / (ow - 1) as f64 * 2.0 - 1.0,
            );
            let (gx, gy) = (1.05 * (cos * x - sin * y), 1.05 * (sin * x + cos * y));
            [GridCoord::from_num(gx), GridCoord::from_num(gy)]
        })
        .collect();
    let p = ResampleParams::from_scales((0.05, 3), (0.04, -2), true).unwrap();
    let mut out = vec![0i8; oh * ow * shape.c];
    let mut g = c.benchmark_group("resample_bilinear_64ch_128x128_to_200x200");
    g.throughput(Throughput::Elements(out.len() as u64));
    g.bench_function("reference", |b| {
        b.iter(|| {
            resample::resample_bilinear(black_box(&input), shape, &grid, oh, ow, &p, &mut out)
                .unwrap()
        })
    });
    g.bench_function("portable", |b| {
        b.iter(|| {
            portable::resample::resample_bilinear(
                black_box(&input),
                shape,
                &grid,
                oh,
                ow,
                &p,
                &mut out,
            )
            .unwrap()
        })
    });
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch", |b| {
        b.iter(|| {
            quadbev_core::kernels::x86_64::resample::resample_bilinear(
                black_box(&input),
                shape,
                &grid,
                oh,
                ow,
                &p,
                &mut out,
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
