//! Convolution family throughput. Criterion's `Throughput::Elements` is set to the layer's
//! multiply-accumulates, so its "elem/s" reads as MAC/s (Gelem/s = GMAC/s); each bench also
//! prints a best-of-5 GMAC/s line. First the reference, then the dispatch entry point `conv2d`
//! on the path the detected kernel table picks (`KernelTable::detect().conv_path`, what the
//! executor runs; the row name says the path), then every conv path of this target forced
//! (portable, AVX2, AVX-VNNI and, not depthwise, AVX-512 VNNI u8s8 on x86-64), where this CPU
//! has it (depthwise on AVX2 / AVX-VNNI: the channel loop with the vector requantization); a
//! path the CPU lacks is reported as skipped.
//!
//! `cargo bench --bench conv -- --warm-up-time 1 --measurement-time 3`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{conv2d_reference, Conv2dParams, ConvGeometry, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::table::{Family, KernelTable, Target};
use quadbev_core::kernels::transpose_conv::{transpose_conv2d_reference, TransposeConv2dParams};
use quadbev_core::kernels::transpose_conv_phases::{transpose_conv2d_phases, Phases};
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use std::hint::black_box;
use std::time::Instant;

struct Data {
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Vec<i32>,
    mults: Vec<QuantizedMultiplier>,
}

fn data(input_len: usize, weights_len: usize, oc: usize) -> Data {
    let mut r = quadbev_rng::XorShift32::new(0x1234_5678);
    Data {
        x: (0..input_len).map(|_| r.code_i8()).collect(),
        w: (0..weights_len).map(|_| r.weight_i8()).collect(),
        bias: (0..oc)
            .map(|_| (r.next_u32() % 2001) as i32 - 1000)
            .collect(),
        mults: (0..oc)
            .map(|_| QuantizedMultiplier::from_real(2e-4).unwrap())
            .collect(),
    }
}

fn requant(m: &[QuantizedMultiplier]) -> Requant<'_> {
    Requant {
        multipliers: m,
        output_zero_point: -5,
        clamp: Clamp { min: -5, max: 127 },
        rounding: Rounding::Double,
    }
}

/// Prints best-of-5 GMAC/s of `f` (elements = MACs).
fn report(name: &str, macs: u64, mut f: impl FnMut()) {
    f();
    let best = (0..5)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    println!("{name}: {:.2} GMAC/s", macs as f64 / best / 1e9);
}

fn conv_group(c: &mut Criterion, name: &str, params: Conv2dParams, is: Nhwc, oc: usize) {
    let os = params.output_shape(is, oc).unwrap();
    let g: ConvGeometry = params.geometry(is, os).unwrap();
    let macs = (g.output_len * g.depth) as u64;
    let d = data(g.input_len, g.weights_len, oc);
    let rq = requant(&d.mults);
    let mut out = vec![0i8; g.output_len];

    let mut group = c.benchmark_group(name);
    // Elements = multiply-accumulates: elem/s is MAC/s.
    group.throughput(Throughput::Elements(macs));
    group.sample_size(10);
    let run_ref = |out: &mut [i8]| {
        conv2d_reference(&params, is, &d.x, &d.w, Some(&d.bias), &rq, os, out).unwrap()
    };
    report(&format!("{name}/reference"), macs, || run_ref(&mut out));
    group.bench_function(BenchmarkId::new("reference", macs), |b| {
        b.iter(|| run_ref(black_box(&mut out)))
    });
    // The dispatch rule's path (the row name says which), then each path forced through the
    // same entry point with weights packed for it, where the CPU has it (u8s8 only for
    // non-depthwise layers, whose layout it packs).
    let dispatch = KernelTable::detect().conv_path(&g);
    let mut rows = vec![(format!("dispatch_{dispatch:?}"), dispatch)];
    rows.extend(
        Target::current()
            .conv_candidates(&g)
            .map(|p| (p.name().to_string(), p)),
    );
    for (label, path) in rows {
        if !path.available() {
            let why = path.kernel().requires().unwrap_or("?");
            println!("{name}/{label}: skipped: CPU lacks {why}");
            continue;
        }
        let len = ConvWeights::packed_len(&g, path).unwrap();
        let (mut s16, mut s8, mut s32) = (
            vec![0i16; len.i16s],
            vec![0i8; len.i8s],
            vec![0i32; len.i32s],
        );
        let storage = ConvStorage {
            i16s: &mut s16,
            i8s: &mut s8,
            i32s: &mut s32,
        };
        let weights = ConvWeights::pack(&g, path, &d.w, storage).unwrap();
        let sl = conv_scratch_len(&g, path, os.h).unwrap();
        let (mut d16, mut d8) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
        let mut run = |out: &mut [i8]| {
            let scratch = ConvScratch {
                i16s: &mut d16,
                u8s: &mut d8,
            };
            conv2d(is, &d.x, &weights, Some(&d.bias), &rq, os, out, scratch).unwrap()
        };
        report(&format!("{name}/{label}"), macs, || run(&mut out));
        group.bench_function(BenchmarkId::new(label, macs), |b| {
            b.iter(|| run(black_box(&mut out)))
        });
    }
    group.finish();
}

fn conv3x3(c: &mut Criterion) {
    // 64 -> 64 on 1x128x128, padding 1: 0.604 GMAC.
    let p = Conv2dParams {
        padding: Padding::same(1),
        input_zero_point: -7,
        ..Conv2dParams::square(3)
    };
    conv_group(
        c,
        "conv3x3_64to64_128x128",
        p,
        Nhwc::new(1, 128, 128, 64),
        64,
    );
}

fn depthwise3x3(c: &mut Criterion) {
    // 128 channels at 64x64, padding 1: 4.7 MMAC.
    let p = Conv2dParams {
        padding: Padding::same(1),
        groups: 128,
        input_zero_point: 3,
        ..Conv2dParams::square(3)
    };
    conv_group(
        c,
        "depthwise3x3_128ch_64x64",
        p,
        Nhwc::new(1, 64, 64, 128),
        128,
    );
}

fn pointwise(c: &mut Criterion) {
    // 256 -> 128 at 64x64: 134 MMAC.
    let p = Conv2dParams {
        input_zero_point: 11,
        ..Conv2dParams::square(1)
    };
    conv_group(
        c,
        "pointwise1x1_256to128_64x64",
        p,
        Nhwc::new(1, 64, 64, 256),
        128,
    );
}

fn transpose_x2(c: &mut Criterion) {
    // x2 learned upsampling, kernel 4, stride 2, padding 1: 64 -> 32 channels, 64x64 -> 128x128.
    // Each output sees 2x2 of the 4x4 taps: MACs = 128 * 128 * 32 * 4 * 64 = 134 MMAC.
    let p = TransposeConv2dParams {
        padding: Padding::same(1),
        input_zero_point: 2,
        ..TransposeConv2dParams::new(4, 2)
    };
    let is = Nhwc::new(1, 64, 64, 64);
    let oc = 32;
    let os = p.output_shape(is, oc).unwrap();
    let macs = (os.len().unwrap() * 4 * is.c) as u64;
    let d = data(is.len().unwrap(), oc * 16 * is.c, oc);
    let rq = requant(&d.mults);
    let mut out = vec![0i8; os.len().unwrap()];
    let mut group = c.benchmark_group("transpose_conv_x2_k4_64to32_64x64");
    // Elements = multiply-accumulates.
    group.throughput(Throughput::Elements(macs));
    group.sample_size(10);
    let run_ref = |out: &mut [i8]| {
        transpose_conv2d_reference(&p, is, &d.x, &d.w, Some(&d.bias), &rq, os, out).unwrap()
    };
    report("transpose_conv_x2/reference", macs, || run_ref(&mut out));
    group.bench_function(BenchmarkId::new("reference", macs), |b| {
        b.iter(|| run_ref(black_box(&mut out)))
    });
    // Every transposed conv of this target's kernel table where the CPU has it.
    for &k in Target::current().kernels(Family::TransposeConv2d) {
        let label = k.name();
        let Ok(table) = KernelTable::portable().with(Family::TransposeConv2d, k) else {
            let why = k.requires().unwrap_or("?");
            println!("transpose_conv_x2/{label}: skipped: CPU lacks {why}");
            continue;
        };
        let run = |out: &mut [i8]| {
            table
                .transpose_conv2d(&p, is, &d.x, &d.w, Some(&d.bias), &rq, os, out)
                .unwrap()
        };
        report(&format!("transpose_conv_x2/{label}"), macs, || {
            run(&mut out)
        });
        group.bench_function(BenchmarkId::new(label, macs), |b| {
            b.iter(|| run(black_box(&mut out)))
        });
    }
    // The phase convolutions (what the engine runs for this layer) on every conv path of the
    // target that runs row ranges, packing included, 4 phase rows a band as the engine runs.
    let phases = Phases::of(&p, is, os).unwrap().expect("decomposes");
    for &path in Target::current().conv_paths() {
        let label = format!("phases_{}", path.name());
        if path == ConvPath::Thumbv7emDsp {
            continue;
        }
        if !path.available() {
            println!(
                "transpose_conv_x2/{label}: skipped: CPU lacks {}",
                path.kernel().requires().unwrap_or("?")
            );
            continue;
        }
        let mut scratch = vec![0i16; phases.scratch_i16s(path, 4).unwrap()];
        let mut run = |out: &mut [i8]| {
            transpose_conv2d_phases(
                &p,
                is,
                &d.x,
                &d.w,
                Some(&d.bias),
                &rq,
                os,
                out,
                path,
                4,
                &mut scratch,
            )
            .unwrap()
        };
        report(&format!("transpose_conv_x2/{label}"), macs, || {
            run(&mut out)
        });
        group.bench_function(BenchmarkId::new(label, macs), |b| {
            b.iter(|| run(black_box(&mut out)))
        });
    }
    group.finish();
}

criterion_group!(benches, conv3x3, depthwise3x3, pointwise, transpose_x2);
criterion_main!(benches);
