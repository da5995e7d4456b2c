//! Measures the int8 conv 3x3 64->64 (padding 1) on a 1x128x128 map, the layer of the
//! onnxruntime comparison (`tools/ort_conv_compare.sh`), and prints one JSON object:
//! GMAC/s of the dispatch entry point `conv2d` on the path the detected kernel table picks
//! (`KernelTable::detect().conv_path`, what the executor runs), then of each path forced:
//! reference, portable, AVX2, AVX-VNNI and AVX-512 VNNI `u8 x s8` (best of `--repeats`,
//! default 7; `null` for a path this CPU lacks).
//!
//! `cargo run --release --example conv_gmacs -- [--repeats N] [--size HxW] [--band ROWS] [--skip-reference]`
//!
//! `--band` sets the output rows per scratch band of the dispatch entry point (default: the
//! whole map in one band; the forced paths always use one band).

use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::table::KernelTable;
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut repeats = 7usize;
    let (mut h, mut w) = (128usize, 128usize);
    let mut skip_reference = false;
    let mut band: Option<usize> = None;
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--repeats" => {
                repeats = args[i + 1].parse().expect("--repeats N");
                i += 1;
            }
            "--size" => {
                let (a, b) = args[i + 1].split_once('x').expect("--size HxW");
                h = a.parse().expect("H");
                w = b.parse().expect("W");
                i += 1;
            }
            "--band" => {
                band = Some(args[i + 1].parse().expect("--band ROWS"));
                i += 1;
            }
            "--skip-reference" => skip_reference = true,
            other => panic!("unknown argument {other}"),
        }
        i += 1;
    }
    let c = 64usize;
    let params = Conv2dParams {
        padding: Padding::same(1),
        input_zero_point: -7,
        ..Conv2dParams::square(3)
    };
    let is = Nhwc::new(1, h, w, c);
    let os = params.output_shape(is, c).expect("shape");
    let g = params.geometry(is, os).expect("geometry");
    let macs = (os.h * os.w * c * 9 * c) as f64;
    // Deterministic pseudo-random data.
    let mut r = quadbev_rng::XorShift32::new(0x9e37_79b9);
    let x: Vec<i8> = (0..g.input_len).map(|_| r.code_i8()).collect();
    let wts: Vec<i8> = (0..g.weights_len).map(|_| r.weight_i8()).collect();
    let bias: Vec<i32> = (0..c)
        .map(|_| (r.next_u32() % 20001) as i32 - 10000)
        .collect();
    let mults: Vec<QuantizedMultiplier> = (0..c)
        .map(|_| {
            QuantizedMultiplier::from_real(1e-4 * (1.0 + (r.next_u32() % 100) as f64 / 50.0))
                .unwrap()
        })
        .collect();
    let rq = Requant {
        multipliers: &mults,
        output_zero_point: 3,
        clamp: Clamp { min: 3, max: 127 },
        rounding: Rounding::Double,
    };
    let mut out = vec![0i8; g.output_len];
    let mut want = vec![0i8; g.output_len];

    let best = |f: &mut dyn FnMut(), n: usize| -> f64 {
        // Warm-up (caches, clocks): three runs, so the first path measured is not penalised.
        for _ in 0..3 {
            f();
        }
        let mut best = f64::INFINITY;
        for _ in 0..n {
            let t = Instant::now();
            f();
            best = best.min(t.elapsed().as_secs_f64());
        }
        macs / best / 1e9
    };

    let reference = if skip_reference {
        None
    } else {
        Some(best(
            &mut || {
                conv2d_reference(&params, is, &x, &wts, Some(&bias), &rq, os, &mut want).unwrap()
            },
            1,
        ))
    };
    // One path through the dispatch entry point `conv2d`, weights packed for that path; `None`
    // when the CPU lacks it. Checked against the reference unless `--skip-reference`.
    let mut measure = |path: ConvPath, band_rows: usize| -> Option<f64> {
        if !path.available() {
            return None;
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
        let weights = ConvWeights::pack(&g, path, &wts, storage).unwrap();
        let sl = conv_scratch_len(&g, path, band_rows).unwrap();
        let (mut d16, mut d8) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
        let gmacs = best(
            &mut || {
                let scratch = ConvScratch {
                    i16s: &mut d16,
                    u8s: &mut d8,
                };
                conv2d(is, &x, &weights, Some(&bias), &rq, os, &mut out, scratch).unwrap()
            },
            repeats,
        );
        if !skip_reference {
            assert_eq!(out, want, "{path:?} differs from the reference");
        }
        Some(gmacs)
    };
    // The dispatch rule's path (what the executor calls), then each path forced (one band).
    let path = KernelTable::detect().conv_path(&g);
    let dispatch = measure(path, band.unwrap_or(os.h)).expect("the dispatch path is available");
    let portable = measure(ConvPath::Portable, os.h).expect("portable is always available");
    let avx2 = measure(ConvPath::Avx2, os.h);
    let avx_vnni = measure(ConvPath::AvxVnni, os.h);
    let avx512_vnni = measure(ConvPath::Avx512VnniU8S8, os.h);
    let fmt = |v: Option<f64>| v.map_or("null".to_string(), |g| format!("{g:.3}"));
    println!(
        "{{\"layer\": \"conv3x3 {c}->{c} 1x{h}x{w} pad 1\", \"gmac\": {:.4}, \"repeats\": {repeats}, \
         \"dispatch_gmacs\": {dispatch:.3}, \"dispatch_path\": \"{path:?}\", \"reference_gmacs\": {}, \"portable_gmacs\": {portable:.3}, \"avx2_gmacs\": {}, \"avx_vnni_gmacs\": {}, \
         \"avx512_vnni_u8s8_gmacs\": {}}}",
        macs / 1e9,
        fmt(reference),
        fmt(avx2),
        fmt(avx_vnni),
        fmt(avx512_vnni)
    );
}
