//! Softmax: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::axis::AxisLayout;
use crate::kernels::portable;
use crate::kernels::softmax::SoftmaxParams;

/// The portable softmax compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn softmax_avx2(
    input: &[i8],
    layout: AxisLayout,
    params: &SoftmaxParams,
    output: &mut [i8],
) -> Result<()> {
    portable::softmax::softmax(input, layout, params, output)
}

/// The softmax: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn softmax(
    input: &[i8],
    layout: AxisLayout,
    params: &SoftmaxParams,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { softmax_avx2(input, layout, params, output) };
    }
    portable::softmax::softmax(input, layout, params, output)
}
