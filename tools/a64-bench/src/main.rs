//! Runs one conv shape on one conv path `N` times, for instruction counts per call under
//! qemu-aarch64 (`tools/a64_kernel_insns.sh`: per call = (count with N calls - count with 0
//! calls) / N, one binary, the selection on the command line so that code placement is the
//! same for both runs).
//!
//!   a64-bench SHAPE PATH N
//!
//! SHAPE indexes [`SHAPES`] (the four of issue 13, then conv 3x3 64 -> 64 at 128x128), PATH
//! `Target::current().conv_paths()` (portable, aarch64_neon, aarch64_dotprod). Prints
//! `shape=.. path=.. macs=.. calls=.. digest=..`; exits 0, 2 on a bad selection or an error,
//! 3 when this CPU cannot run the path (`skipped=..`).

use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{Conv2dParams, ConvGeometry, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::table::Target;
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use quadbev_rng::SplitMix64;
use std::process::exit;

/// Output rows per band, as the engine runs a conv.
const BAND_ROWS: usize = 4;
/// Output zero point of every shape.
const OUTPUT_ZERO_POINT: i32 = 3;

/// One benchmark shape.
struct Shape {
    name: &'static str,
    params: Conv2dParams,
    input: Nhwc,
    out_c: usize,
    clamp: Clamp,
}

const fn pad1() -> Padding {
    Padding {
        top: 1,
        bottom: 1,
        left: 1,
        right: 1,
    }
}

/// The four shapes of issue 13 (as `firmware/kernels`), then the Cortex-A target shape.
const SHAPES: [Shape; 5] = [
    Shape {
        name: "a_conv3x3_s1_16x16_32x96",
        params: Conv2dParams {
            padding: pad1(),
            input_zero_point: -7,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 16),
        out_c: 16,
        clamp: Clamp::NONE,
    },
    Shape {
        name: "b_conv1x1_32x32_16x48_clamp",
        params: Conv2dParams {
            input_zero_point: 11,
            ..Conv2dParams::square(1)
        },
        input: Nhwc::new(1, 16, 48, 32),
        out_c: 32,
        clamp: Clamp { min: 3, max: 127 },
    },
    Shape {
        name: "c_depthwise3x3_32ch_32x96",
        params: Conv2dParams {
            padding: pad1(),
            groups: 32,
            input_zero_point: -13,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 32),
        out_c: 32,
        clamp: Clamp::NONE,
    },
    Shape {
        name: "d_conv3x3_s2_16x32_32x96",
        params: Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: pad1(),
            input_zero_point: 5,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 16),
        out_c: 32,
        clamp: Clamp::NONE,
    },
    Shape {
        name: "e_conv3x3_s1_64x64_128x128",
        params: Conv2dParams {
            padding: pad1(),
            input_zero_point: -9,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 128, 128, 64),
        out_c: 64,
        clamp: Clamp::NONE,
    },
];

fn fail(msg: &str) -> ! {
    println!("error={msg}");
    exit(2)
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| {
            a.parse()
                .unwrap_or_else(|_| fail("usage: a64-bench SHAPE PATH N"))
        })
        .collect();
    let [shape_i, path_i, calls] = args[..] else {
        fail("usage: a64-bench SHAPE PATH N")
    };
    let paths = Target::current().conv_paths();
    let (Some(s), Some(&path)) = (SHAPES.get(shape_i), paths.get(path_i)) else {
        fail("bad selection")
    };
    if !path.available() {
        println!("skipped={}", path.name());
        exit(3)
    }
    match run(s, shape_i as u64, path, calls) {
        Ok((macs, digest)) => println!(
            "shape={} path={} macs={macs} calls={calls} digest={digest:016x}",
            s.name,
            path.name()
        ),
        Err(e) => fail(&format!("{e:?}")),
    }
}

/// Seeded operands, packing for `path`, then `calls` convolutions; `(MACs per call, FNV-1a
/// 64 of the output)`.
fn run(s: &Shape, seed: u64, path: ConvPath, calls: usize) -> quadbev_core::Result<(usize, u64)> {
    let os = s.params.output_shape(s.input, s.out_c)?;
    let g: ConvGeometry = s.params.geometry(s.input, os)?;
    let mut r = SplitMix64::new(0x5eed ^ seed);
    let input: Vec<i8> = (0..g.input_len).map(|_| r.code_i8()).collect();
    let weights: Vec<i8> = (0..g.weights_len).map(|_| r.weight_i8()).collect();
    let mut bias = vec![0i32; g.output.c];
    let mut mult = vec![QuantizedMultiplier::ZERO; g.output.c];
    for c in 0..g.output.c {
        bias[c] = (r.next_u64() % 20001) as i32 - 10000;
        let real = 1e-4 + r.next_f64() * 2e-2;
        mult[c] = QuantizedMultiplier::from_real(real).unwrap_or(QuantizedMultiplier::ZERO);
    }
    let len = ConvWeights::packed_len(&g, path)?;
    let (mut s16, mut s8, mut s32) = (
        vec![0i16; len.i16s],
        vec![0i8; len.i8s],
        vec![0i32; len.i32s],
    );
    let packed = ConvWeights::pack(
        &g,
        path,
        &weights,
        ConvStorage {
            i16s: &mut s16,
            i8s: &mut s8,
            i32s: &mut s32,
        },
    )?;
    let sl = conv_scratch_len(&g, path, BAND_ROWS)?;
    let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
    let requant = Requant {
        multipliers: &mult,
        output_zero_point: OUTPUT_ZERO_POINT,
        clamp: s.clamp,
        rounding: Rounding::Double,
    };
    let mut out = vec![0i8; g.output_len];
    for _ in 0..calls {
        conv2d(
            g.input,
            &input,
            &packed,
            Some(&bias),
            &requant,
            g.output,
            &mut out,
            ConvScratch {
                i16s: &mut a,
                u8s: &mut b,
            },
        )?;
    }
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &v in &out {
        h ^= v as u8 as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    Ok((g.output_len * g.depth, h))
}
