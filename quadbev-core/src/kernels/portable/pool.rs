//! Max pool, optimized: the window is walked pixel by pixel with the channels innermost, so the
//! running maximum is an elementwise `max` over two contiguous `c`-long slices (vectorized to
//! `pmaxsb`-style instructions). Same results as [`crate::kernels::pool::max_pool`].

use crate::error::Result;
use crate::kernels::pool::{check_pool, window, PoolParams};
use crate::kernels::Nhwc;

/// Max pool; same contract and results as the reference [`crate::kernels::pool::max_pool`].
pub fn max_pool(input: &[i8], shape: Nhwc, params: &PoolParams, output: &mut [i8]) -> Result<()> {
    let out = check_pool(input, shape, params, output)?;
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let row = w * c;
    let image = h * row;
    let (lo, hi) = (params.clamp.min, params.clamp.max);
    for (n, out_image) in output.chunks_exact_mut(out.h * out.w * c).enumerate() {
        let in_image = &input[n * image..(n + 1) * image];
        for (oy, out_row) in out_image.chunks_exact_mut(out.w * c).enumerate() {
            let (y0, y1) = window(oy, params.stride_h, params.pad_top, params.kernel_h, h);
            for (ox, acc) in out_row.chunks_exact_mut(c).enumerate() {
                let (x0, x1) = window(ox, params.stride_w, params.pad_left, params.kernel_w, w);
                acc.fill(i8::MIN);
                for y in y0..y1 {
                    let src = &in_image[y * row + x0 * c..y * row + x1 * c];
                    for px in src.chunks_exact(c) {
                        for (a, &v) in acc.iter_mut().zip(px) {
                            *a = (*a).max(v);
                        }
                    }
                }
                for a in acc.iter_mut() {
                    *a = (*a).clamp(lo, hi);
                }
            }
        }
    }
    Ok(())
}
