//! Bilinear upsampling, optimized: the taps of a column are computed once per output pixel and
//! the channel loop combines four contiguous `c`-long source slices with the four Q22 product
//! weights (vectorized `i32` multiply-adds and the rounding shift). The accumulator is the same
//! exact integer as the reference's, so results equal
//! [`crate::kernels::upsample::upsample_bilinear`] bit for bit.

use crate::error::{check_len, Result};
use crate::fixed_point::rounding_divide_by_pot;
use crate::kernels::upsample::{bilinear_tap, upsample_shape, AXIS_WEIGHT_BITS, WEIGHT_BITS};
use crate::kernels::Nhwc;

const ONE_AXIS: i32 = 1 << AXIS_WEIGHT_BITS;

/// Bilinear upsampling; same contract and results as the reference.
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
    for (n, out_image) in output.chunks_exact_mut(out.h * out.w * c).enumerate() {
        let in_image = &input[n * h * row..(n + 1) * h * row];
        for (oy, out_row) in out_image.chunks_exact_mut(out.w * c).enumerate() {
            let ty = bilinear_tap(oy, h, out.h, align_corners);
            let r0 = &in_image[ty.i0 * row..(ty.i0 + 1) * row];
            let r1 = &in_image[ty.i1 * row..(ty.i1 + 1) * row];
            for (ox, dst) in out_row.chunks_exact_mut(c).enumerate() {
                let tx = bilinear_tap(ox, w, out.w, align_corners);
                let w00 = (ONE_AXIS - ty.w1) * (ONE_AXIS - tx.w1);
                let w01 = (ONE_AXIS - ty.w1) * tx.w1;
                let w10 = ty.w1 * (ONE_AXIS - tx.w1);
                let w11 = ty.w1 * tx.w1;
                let a = &r0[tx.i0 * c..(tx.i0 + 1) * c];
                let b = &r0[tx.i1 * c..(tx.i1 + 1) * c];
                let d = &r1[tx.i0 * c..(tx.i0 + 1) * c];
                let e = &r1[tx.i1 * c..(tx.i1 + 1) * c];
                for ((((o, &a), &b), &d), &e) in dst.iter_mut().zip(a).zip(b).zip(d).zip(e) {
                    let acc = w00 * a as i32 + w01 * b as i32 + w10 * d as i32 + w11 * e as i32;
                    *o = rounding_divide_by_pot(acc, WEIGHT_BITS as i32) as i8;
                }
            }
        }
    }
    Ok(())
}
