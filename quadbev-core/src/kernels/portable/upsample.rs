//! Bilinear upsampling, optimized. Output columns are processed in blocks of 64 whose taps
//! (two source columns and a Q11 weight each: integer divisions) are computed once per block
//! and reused for every row; per output pixel the channel loop combines four contiguous
//! `c`-long source slices with the four Q22 product weights (`i32` multiply-adds and the
//! rounding shift, no bounds checks inside). The accumulator is the same exact integer as the
//! reference's, so results equal [`crate::kernels::upsample::upsample_bilinear`] bit for bit.

use crate::error::{check_len, Result};
use crate::fixed_point::rounding_divide_by_pot;
use crate::kernels::upsample::{bilinear_tap, upsample_shape, Tap, AXIS_WEIGHT_BITS, WEIGHT_BITS};
use crate::kernels::Nhwc;

const ONE_AXIS: i32 = 1 << AXIS_WEIGHT_BITS;
/// Output columns per block of precomputed taps (stack: 64 taps).
const COLS: usize = 64;

/// Bilinear upsampling; same contract and results as the reference.
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn upsample_bilinear(
    input: &[i8],
    shape: Nhwc,
    factor_h: usize,
    factor_w: usize,
    align_corners: bool,
    output: &mut [i8],
) -> Result<()> {
    let out = upsample_shape(shape, factor_h, factor_w)?;
    check_len("upsample input", shape.len()?, input.len())?;
    check_len("upsample output", out.len()?, output.len())?;
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let row = w * c;
    let out_row = out.w * c;
    let mut taps = [Tap {
        i0: 0,
        i1: 0,
        w1: 0,
    }; COLS];
    let mut col0 = 0;
    while col0 < out.w {
        let cols = (out.w - col0).min(COLS);
        for (k, t) in taps[..cols].iter_mut().enumerate() {
            *t = bilinear_tap(col0 + k, w, out.w, align_corners);
        }
        for n in 0..out.n {
            let in_image = &input[n * h * row..(n + 1) * h * row];
            for oy in 0..out.h {
                let ty = bilinear_tap(oy, h, out.h, align_corners);
                let r0 = &in_image[ty.i0 * row..(ty.i0 + 1) * row];
                let r1 = &in_image[ty.i1 * row..(ty.i1 + 1) * row];
                let base = (n * out.h + oy) * out_row + col0 * c;
                let dst_row = &mut output[base..base + cols * c];
                for (dst, tx) in dst_row.chunks_exact_mut(c).zip(&taps[..cols]) {
                    let w00 = (ONE_AXIS - ty.w1) * (ONE_AXIS - tx.w1);
                    let w01 = (ONE_AXIS - ty.w1) * tx.w1;
                    let w10 = ty.w1 * (ONE_AXIS - tx.w1);
                    let w11 = ty.w1 * tx.w1;
                    let a = &r0[tx.i0 * c..(tx.i0 + 1) * c];
                    let b = &r0[tx.i1 * c..(tx.i1 + 1) * c];
                    let d = &r1[tx.i0 * c..(tx.i0 + 1) * c];
                    let e = &r1[tx.i1 * c..(tx.i1 + 1) * c];
                    let dst = &mut dst[..c];
                    for i in 0..c {
                        let acc = w00 * a[i] as i32
                            + w01 * b[i] as i32
                            + w10 * d[i] as i32
                            + w11 * e[i] as i32;
                        dst[i] = rounding_divide_by_pot(acc, WEIGHT_BITS as i32) as i8;
                    }
                }
            }
        }
        col0 += cols;
    }
    Ok(())
}
