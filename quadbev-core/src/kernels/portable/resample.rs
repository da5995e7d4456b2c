//! Bilinear resampling, optimized: the four corners of a sample and their Q22 weights are
//! computed once per output pixel (a corner outside the input gets weight 0 and points at a
//! valid pixel), then the channel loop combines four contiguous `c`-long slices in `i32` and
//! requantizes. The accumulator is the same exact integer as the reference's (an out-of-bounds
//! corner adds `0 * (x - zp) = 0`), so results equal
//! [`crate::kernels::resample::resample_bilinear`] bit for bit.

use crate::error::Result;
use crate::kernels::resample::{
    axis_sample, check_resample, GridCoord, ResampleParams, AXIS_WEIGHT_BITS,
};
use crate::kernels::Nhwc;

use super::requant::BlockRequant;

const ONE_AXIS: i32 = 1 << AXIS_WEIGHT_BITS;
/// Channels processed per accumulator block (stack: 256 bytes).
const BLOCK: usize = 64;

/// The index (clamped into `[0, size)`) and weight of both taps along one axis; a tap outside
/// the input weighs 0.
#[inline]
fn taps(i0: i64, w1: i32, size: usize) -> [(usize, i32); 2] {
    let size = size as i64;
    let tap = |i: i64, w: i32| {
        if (0..size).contains(&i) {
            (i as usize, w)
        } else {
            (0, 0)
        }
    };
    [tap(i0, ONE_AXIS - w1), tap(i0 + 1, w1)]
}

/// Bilinear resampling; same contract and results as the reference.
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn resample_bilinear(
    input: &[i8],
    shape: Nhwc,
    grid: &[[GridCoord; 2]],
    out_h: usize,
    out_w: usize,
    params: &ResampleParams,
    output: &mut [i8],
) -> Result<()> {
    check_resample(input, shape, grid, out_h, out_w, params, output)?;
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let image = h * w * c;
    let zp = params.input_zero_point;
    let pixels = out_h * out_w;
    let requant = BlockRequant::new(
        params.multiplier,
        params.rounding,
        params.output_zero_point,
        i8::MIN,
        i8::MAX,
    );
    for (n, out_image) in output.chunks_exact_mut(pixels * c).enumerate() {
        let in_image = &input[n * image..(n + 1) * image];
        let grid = &grid[n * pixels..(n + 1) * pixels];
        for (dst, &[gx, gy]) in out_image.chunks_exact_mut(c).zip(grid) {
            let sx = axis_sample(gx, w, params.align_corners);
            let sy = axis_sample(gy, h, params.align_corners);
            let [(y0, wy0), (y1, wy1)] = taps(sy.i0, sy.w1, h);
            let [(x0, wx0), (x1, wx1)] = taps(sx.i0, sx.w1, w);
            let corner = |y: usize, x: usize| &in_image[(y * w + x) * c..(y * w + x + 1) * c];
            let (a, b, d, e) = (
                corner(y0, x0),
                corner(y0, x1),
                corner(y1, x0),
                corner(y1, x1),
            );
            let (w00, w01, w10, w11) = (wy0 * wx0, wy0 * wx1, wy1 * wx0, wy1 * wx1);
            let mut start = 0;
            while start < c {
                let end = (start + BLOCK).min(c);
                let len = end - start;
                let mut acc = [0i32; BLOCK];
                let acc = &mut acc[..len];
                let (a, b, d, e) = (
                    &a[start..end],
                    &b[start..end],
                    &d[start..end],
                    &e[start..end],
                );
                for i in 0..len {
                    acc[i] = w00 * (a[i] as i32 - zp)
                        + w01 * (b[i] as i32 - zp)
                        + w10 * (d[i] as i32 - zp)
                        + w11 * (e[i] as i32 - zp);
                }
                requant.run(acc, &mut dst[start..end]);
                start = end;
            }
        }
    }
    Ok(())
}
