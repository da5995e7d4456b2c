//! Max pool, optimized and separable: for each output row the window's rows are first reduced
//! vertically over a run of input columns (one long elementwise `max` over contiguous
//! `columns * c` bytes, which vectorizes fully) into a 2 KiB stack buffer, then each output
//! pixel takes the horizontal max of `kernel_w` `c`-long slices of that buffer. A 3x3 window
//! costs 3 + 3 vector maxima per output instead of 9. Max is exact and associative, so results
//! equal [`crate::kernels::pool::max_pool`] bit for bit. When `kernel_w * c` exceeds the buffer
//! the kernel walks each window directly (same results).

use crate::error::Result;
use crate::kernels::pool::{check_pool, window, PoolParams};
use crate::kernels::Nhwc;

/// Bytes of the vertical-max buffer.
const VBUF: usize = 2048;

#[inline(always)]
fn max_into(acc: &mut [i8], src: &[i8]) {
    for (a, &v) in acc.iter_mut().zip(src) {
        *a = (*a).max(v);
    }
}

/// Max pool; same contract and results as the reference [`crate::kernels::pool::max_pool`].
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn max_pool(input: &[i8], shape: Nhwc, params: &PoolParams, output: &mut [i8]) -> Result<()> {
    let out = check_pool(input, shape, params, output)?;
    let (h, w, c) = (shape.h, shape.w, shape.c);
    let row = w * c;
    let image = h * row;
    let (lo, hi) = (params.clamp.min, params.clamp.max);
    let xwin = |ox: usize| window(ox, params.stride_w, params.pad_left, params.kernel_w, w);
    let separable = params.kernel_w * c <= VBUF;
    let mut vbuf = [0i8; VBUF];
    for (n, out_image) in output.chunks_exact_mut(out.h * out.w * c).enumerate() {
        let in_image = &input[n * image..(n + 1) * image];
        for (oy, out_row) in out_image.chunks_exact_mut(out.w * c).enumerate() {
            let (y0, y1) = window(oy, params.stride_h, params.pad_top, params.kernel_h, h);
            if !separable {
                for (ox, acc) in out_row.chunks_exact_mut(c).enumerate() {
                    let (x0, x1) = xwin(ox);
                    acc.copy_from_slice(&in_image[y0 * row + x0 * c..y0 * row + (x0 + 1) * c]);
                    for y in y0..y1 {
                        for px in in_image[y * row + x0 * c..y * row + x1 * c].chunks_exact(c) {
                            max_into(acc, px);
                        }
                    }
                    for a in acc.iter_mut() {
                        *a = (*a).clamp(lo, hi);
                    }
                }
                continue;
            }
            let max_cols = VBUF / c;
            let mut ox = 0;
            while ox < out.w {
                // The longest run of outputs whose input columns fit the buffer (windows are
                // monotonic in ox; one window always fits since kernel_w * c <= VBUF).
                let xl = xwin(ox).0;
                let mut ox_end = ox + 1;
                while ox_end < out.w && xwin(ox_end).1 - xl <= max_cols {
                    ox_end += 1;
                }
                let xh = xwin(ox_end - 1).1;
                let v = &mut vbuf[..(xh - xl) * c];
                v.copy_from_slice(&in_image[y0 * row + xl * c..y0 * row + xh * c]);
                for y in y0 + 1..y1 {
                    max_into(v, &in_image[y * row + xl * c..y * row + xh * c]);
                }
                for (o, acc) in (ox..ox_end).zip(out_row[ox * c..ox_end * c].chunks_exact_mut(c)) {
                    let (x0, x1) = xwin(o);
                    acc.copy_from_slice(&v[(x0 - xl) * c..(x0 - xl + 1) * c]);
                    for x in x0 + 1..x1 {
                        max_into(acc, &v[(x - xl) * c..(x - xl + 1) * c]);
                    }
                    for a in acc.iter_mut() {
                        *a = (*a).clamp(lo, hi);
                    }
                }
                ox = ox_end;
            }
        }
    }
    Ok(())
}
