//! Max pool: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::pool::PoolParams;
use crate::kernels::portable;
use crate::kernels::Nhwc;

/// The portable max pool compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn max_pool_avx2(
    input: &[i8],
    shape: Nhwc,
    params: &PoolParams,
    output: &mut [i8],
) -> Result<()> {
    portable::pool::max_pool(input, shape, params, output)
}

/// The max pool: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn max_pool(input: &[i8], shape: Nhwc, params: &PoolParams, output: &mut [i8]) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { max_pool_avx2(input, shape, params, output) };
    }
    portable::pool::max_pool(input, shape, params, output)
}
