//! Softmax, optimized. With int8 input the difference `x - max` takes at most 256 values, so
//! its exp (step 3 of the reference) and the exp's Q12.19 sum term (step 4) are tabulated once
//! per call (two 256-entry `i32` tables, 2 KiB of stack, filled by the reference's own step
//! functions; a difference below `diff_min` tabulates exp 0, which yields the reference's 0 sum
//! term and `-128` output). Per row the work is a max, table reads for the sum, one reciprocal
//! and one multiply-and-shift per element: results equal
//! [`crate::kernels::softmax::softmax`] bit for bit.

use crate::error::Result;
use crate::fixed_point::rounding_divide_by_pot;
use crate::kernels::axis::AxisLayout;
use crate::kernels::softmax::{
    check_softmax, output_of_exp, reciprocal_of_sum, SoftmaxParams, ACCUMULATION_INTEGER_BITS,
};

/// Softmax; same contract and results as the reference.
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn softmax(
    input: &[i8],
    layout: AxisLayout,
    params: &SoftmaxParams,
    output: &mut [i8],
) -> Result<()> {
    check_softmax(input, layout, params, output)?;
    // exp_t[k] = exp(-k), sum_t[k] = its sum term, for a difference -k, k in 0..=255.
    let mut exp_t = [0i32; 256];
    let mut sum_t = [0i32; 256];
    for k in 0..256usize {
        exp_t[k] = params.exp_of_diff(-(k as i32));
        sum_t[k] = rounding_divide_by_pot(exp_t[k], ACCUMULATION_INTEGER_BITS);
    }
    let (axis, inner) = (layout.axis, layout.inner);
    if inner == 1 {
        for (x, y) in input.chunks_exact(axis).zip(output.chunks_exact_mut(axis)) {
            let max = x.iter().copied().fold(i8::MIN, i8::max);
            let idx = |v: i8| (max as i32 - v as i32) as u8 as usize;
            let sum: i32 = x.iter().map(|&v| sum_t[idx(v)]).sum();
            let (scale, k) = reciprocal_of_sum(sum);
            for (o, &v) in y.iter_mut().zip(x) {
                *o = output_of_exp(exp_t[idx(v)], scale, k);
            }
        }
        return Ok(());
    }
    let block = axis * inner;
    for (x, y) in input
        .chunks_exact(block)
        .zip(output.chunks_exact_mut(block))
    {
        for i in 0..inner {
            let max = (0..axis).map(|a| x[a * inner + i]).fold(i8::MIN, i8::max);
            let idx = |v: i8| (max as i32 - v as i32) as u8 as usize;
            let sum: i32 = (0..axis).map(|a| sum_t[idx(x[a * inner + i])]).sum();
            let (scale, k) = reciprocal_of_sum(sum);
            for a in 0..axis {
                y[a * inner + i] = output_of_exp(exp_t[idx(x[a * inner + i])], scale, k);
            }
        }
    }
    Ok(())
}
