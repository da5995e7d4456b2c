//! The row-range kernels the engine's workers run (feature `threads`): any split of a layer's
//! output rows into ranges, each run on its own with its own scratch, gives the reference's
//! bytes: rows not divisible by the part count, more parts than rows (empty ranges), ranges
//! that span two images of a batch, every conv path of this target and CPU, and the
//! transposed convolution. A range outside the output is an error.

use core::ops::Range;

use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d_rows, conv_scratch_len, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::table::{KernelTable, Target};
use quadbev_core::kernels::transpose_conv::{
    transpose_conv2d_reference, transpose_conv2d_rows, TransposeConv2dParams,
};
use quadbev_core::kernels::{Clamp, Nhwc, Requant};

/// The `i`-th of `parts` balanced ranges of `0..rows`.
fn part(rows: usize, parts: usize, i: usize) -> Range<usize> {
    let (q, r) = (rows / parts, rows % parts);
    let start = i * q + i.min(r);
    start..start + q + usize::from(i < r)
}

/// Part counts to try for `rows` rows: 1, 2, 3, 4, 7 and more parts than rows.
fn part_counts(rows: usize) -> [usize; 6] {
    [1, 2, 3, 4, 7, rows + 2]
}

fn multipliers(n: usize) -> Vec<QuantizedMultiplier> {
    (0..n)
        .map(|i| QuantizedMultiplier::from_real(0.0007 * (i + 1) as f64).unwrap())
        .collect()
}

fn requant(m: &[QuantizedMultiplier]) -> Requant<'_> {
    Requant {
        multipliers: m,
        output_zero_point: -3,
        clamp: Clamp {
            min: -120,
            max: 110,
        },
        rounding: Rounding::Double,
    }
}

/// General 3x3 stride 2 with uneven padding over a batch of 2 (5 output rows an image: a
/// range may span both), a 1x1, a depthwise 3x3 and a grouped layer; (params, input, out c).
fn conv_cases() -> Vec<(Conv2dParams, Nhwc, usize)> {
    let pad = Padding {
        top: 1,
        bottom: 2,
        left: 0,
        right: 1,
    };
    vec![
        (
            Conv2dParams {
                stride_h: 2,
                stride_w: 2,
                padding: pad,
                input_zero_point: 4,
                ..Conv2dParams::square(3)
            },
            Nhwc::new(2, 9, 7, 5),
            19,
        ),
        (
            Conv2dParams {
                input_zero_point: -7,
                ..Conv2dParams::square(1)
            },
            Nhwc::new(1, 3, 5, 24),
            40,
        ),
        (
            Conv2dParams {
                groups: 21,
                padding: Padding {
                    top: 1,
                    bottom: 1,
                    left: 1,
                    right: 1,
                },
                input_zero_point: 9,
                ..Conv2dParams::square(3)
            },
            Nhwc::new(3, 1, 6, 21),
            21,
        ),
        (
            Conv2dParams {
                groups: 2,
                padding: pad,
                ..Conv2dParams::square(3)
            },
            Nhwc::new(1, 7, 4, 6),
            10,
        ),
    ]
}

#[test]
fn conv_row_ranges_give_the_reference_bytes_for_any_split() {
    for (p, is, oc) in conv_cases() {
        let os = p.output_shape(is, oc).unwrap();
        let g = p.geometry(is, os).unwrap();
        let x: Vec<i8> = (0..g.input_len).map(|i| (i * 71 % 256) as i8).collect();
        let w: Vec<i8> = (0..g.weights_len)
            .map(|i| ((i * 29 % 255) as i32 - 127) as i8)
            .collect();
        let bias: Vec<i32> = (0..oc as i32).map(|i| 37 * i - 300).collect();
        let m = multipliers(oc);
        let rq = requant(&m);
        let mut want = vec![0i8; g.output_len];
        conv2d_reference(&p, is, &x, &w, Some(&bias), &rq, os, &mut want).unwrap();
        let rows = os.n * os.h;
        let row_bytes = os.w * os.c;
        let mut tried = 0;
        for &path in Target::current().conv_paths() {
            if !path.available() || !path.fits(&g) {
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
            let wts = ConvWeights::pack(&g, path, &w, storage).unwrap();
            for parts in part_counts(rows) {
                let mut got = vec![0x55u8 as i8; g.output_len];
                let mut rest = &mut got[..];
                for i in 0..parts {
                    let r = part(rows, parts, i);
                    let (out, tail) = rest.split_at_mut(r.len() * row_bytes);
                    rest = tail;
                    // One row of band: the smallest scratch, the most band starts.
                    let sl = conv_scratch_len(&g, path, 1).unwrap();
                    let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
                    let scratch = ConvScratch {
                        i16s: &mut a,
                        u8s: &mut b,
                    };
                    conv2d_rows(is, &x, &wts, Some(&bias), &rq, os, r, out, scratch).unwrap();
                }
                assert_eq!(got, want, "{path:?} {is:?} parts {parts}");
            }
            // Outside the output, or an output of the wrong length: errors.
            let sl = conv_scratch_len(&g, path, 1).unwrap();
            let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
            let mut out = vec![0i8; 2 * row_bytes];
            let scratch = ConvScratch {
                i16s: &mut a,
                u8s: &mut b,
            };
            let r = rows - 1..rows + 1;
            assert!(conv2d_rows(is, &x, &wts, Some(&bias), &rq, os, r, &mut out, scratch).is_err());
            let scratch = ConvScratch {
                i16s: &mut a,
                u8s: &mut b,
            };
            let r = 0..1;
            assert!(conv2d_rows(is, &x, &wts, Some(&bias), &rq, os, r, &mut out, scratch).is_err());
            tried += 1;
        }
        assert!(tried >= 1, "no conv path ran");
    }
}

#[test]
fn transpose_conv_row_ranges_give_the_reference_bytes_for_any_split() {
    let p = TransposeConv2dParams {
        padding: Padding {
            top: 1,
            bottom: 0,
            left: 0,
            right: 1,
        },
        input_zero_point: -5,
        ..TransposeConv2dParams::new(3, 2)
    };
    let is = Nhwc::new(2, 3, 4, 6);
    let oc = 5;
    let os = p.output_shape(is, oc).unwrap();
    let x: Vec<i8> = (0..is.len().unwrap())
        .map(|i| (i * 53 % 256) as i8)
        .collect();
    let w: Vec<i8> = (0..oc * 9 * is.c)
        .map(|i| ((i * 31 % 255) as i32 - 127) as i8)
        .collect();
    let bias: Vec<i32> = (0..oc as i32).map(|i| 11 * i - 20).collect();
    let m = multipliers(oc);
    let rq = requant(&m);
    let mut want = vec![0i8; os.len().unwrap()];
    transpose_conv2d_reference(&p, is, &x, &w, Some(&bias), &rq, os, &mut want).unwrap();
    let rows = os.n * os.h;
    let row_bytes = os.w * os.c;
    for table in [KernelTable::portable(), KernelTable::detect()] {
        for parts in part_counts(rows) {
            let mut got = vec![0x55u8 as i8; want.len()];
            let mut rest = &mut got[..];
            for i in 0..parts {
                let r = part(rows, parts, i);
                let (out, tail) = rest.split_at_mut(r.len() * row_bytes);
                rest = tail;
                table
                    .transpose_conv2d_rows(&p, is, &x, &w, Some(&bias), &rq, os, r, out)
                    .unwrap();
            }
            assert_eq!(got, want, "parts {parts}");
        }
    }
    let mut out = vec![0i8; row_bytes];
    let r = rows..rows + 1;
    assert!(transpose_conv2d_rows(&p, is, &x, &w, Some(&bias), &rq, os, r, &mut out).is_err());
}
