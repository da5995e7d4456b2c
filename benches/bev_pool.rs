//! INT8 BEV pooling (BEVPoolV2) at paper size: 6 cameras, 118 depth bins, 16 x 44 features,
//! 128 x 128 grid, 80 channels, tables from the host builder on the default nuScenes-like rig.
//! Throughput element: one multiply-accumulate (kept points x channels).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::bev::pool::{self, BevPoolParams};
use quadbev_core::kernels::portable;
use quadbev_host::bev::{build_pool_tables, BevGrid, DepthBins};
use quadbev_host::rig::Rig;
use std::hint::black_box;

#[path = "kernel_data/mod.rs"]
mod common;

const CHANNELS: usize = 80;

fn bench(c: &mut Criterion) {
    let depth_bins = DepthBins {
        min: 1.0,
        max: 60.0,
        step: 0.5,
    };
    let host = build_pool_tables(
        &Rig::nuscenes_like(704, 256),
        &depth_bins,
        &BevGrid::paper(),
        16,
        44,
    )
    .unwrap();
    let core = host.to_core_layout().unwrap();
    let tables = core.validate().unwrap();
    let shape = tables.shape();
    eprintln!(
        "paper tables: {} kept points, {} intervals, longest run {}, {} table bytes",
        tables.kept_points(),
        tables.intervals(),
        tables.longest_run(),
        core.byte_len()
    );
    let depth = common::data(shape.depth_len().unwrap(), 3);
    let feat = common::data(shape.feat_len(CHANNELS).unwrap(), 4);
    let p = BevPoolParams::from_scales((1.0 / 256.0, -128), (0.05, 3), (0.02, -5)).unwrap();
    let mut out = vec![0i8; shape.output_len(CHANNELS).unwrap()];
    let mut g = c.benchmark_group("bev_pool_paper_6x118x16x44_128x128_c80");
    g.throughput(Throughput::Elements(tables.macs(CHANNELS).unwrap() as u64));
    g.bench_function("reference", |b| {
        b.iter(|| {
            pool::bev_pool(&tables, black_box(&depth), &feat, CHANNELS, &p, &mut out).unwrap()
        })
    });
    g.bench_function("portable", |b| {
        b.iter(|| {
            portable::bev_pool::bev_pool(&tables, black_box(&depth), &feat, CHANNELS, &p, &mut out)
                .unwrap()
        })
    });
    #[cfg(target_arch = "x86_64")]
    g.bench_function("x86_64_avx2_dispatch", |b| {
        b.iter(|| {
            quadbev_core::kernels::x86_64::bev_pool::bev_pool(
                &tables,
                black_box(&depth),
                &feat,
                CHANNELS,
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
